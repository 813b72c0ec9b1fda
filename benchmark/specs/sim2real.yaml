# Sim-to-real failure detection (not in the paper): train on every episode of the simulated default dataset,
# test detection on real recordings in the FAILURE dataset's layout (FINO-Net's Baxter data: RGB, depth, audio,
# success/failure labels, no gripper stream), given by --set datasets.real=PATH (a FAILURE-layout folder, imported
# once, or an imported native dataset) or by the profile's datasets. Without one the spec is skipped with one line.
# The rows use the streams both datasets have: CLUE-AI's vision and audio (no gripper), FINO-Net's RGB-D and audio.
name: sim2real
order: 9
title: Sim-to-real failure detection (trained on the simulator, tested on FAILURE-layout recordings)
dataset: default
test_dataset: real
class_map: {SAFE: success, "*": failure}  # the simulator's classes onto the recordings' outcomes
optional: true
seeds: 10  # every training episode is used: seeds vary the initialisation and the training order only
method: clue-ai
task: detection
normal_class: success  # the test data's class
reference: CLUE-AI v + a (7 classes)
variants:
  - {label: CLUE-AI v + a (7 classes), params: {modalities: [frames, audio]}}
  - {label: CLUE-AI v + a (binary), params: {modalities: [frames, audio]}, train_labels: binary}
  - {label: FINO-Net (binary), method: fino-net, train_labels: binary}
outputs:
  - {kind: table, name: sim2real, metrics: [failure_f1, balanced_accuracy, auroc]}
