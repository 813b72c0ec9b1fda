# Failure detection (not in the paper): did anything go wrong, whichever anomaly it was? Each row's failure score
# is the summed probability of every class but SAFE (a binary model's p(failure)), decided a failure at >= 0.5;
# scored by failure-class F1, balanced accuracy and AUROC (docs/benchmark.md, Detection). The 7-class rows are
# the comparative spec's runs exactly (same parameters, so the same config hashes): they are copied, not retrained;
# the binary rows train.
name: detection
order: 8
title: Failure detection (SAFE vs any anomaly)
dataset: default
seeds: 10
method: clue-ai
task: detection
normal_class: SAFE
reference: CLUE-AI (7 classes)  # the row every other row is compared with (paired test, Holm per metric)
variants:
  - {label: CLUE-AI (7 classes), params: {recurrent: lstm}}
  - {label: CLUE-AI (binary), params: {recurrent: lstm}, train_labels: binary}
  - {label: IPCA-HMM, method: ipca-hmm}
  - {label: Violet-LSTM, method: violet-lstm}
  - {label: FINO-Net (binary), method: fino-net, train_labels: binary}  # its paper's task: success vs failure
outputs:
  - {kind: table, name: detection, metrics: [failure_f1, balanced_accuracy, auroc]}
