# One trained CLUE-AI model (the profile's backbone: VGG16, or EfficientNet-Lite0 in the quick profile) explains the first FCA episode of its test split.
name: gradcam
order: 7
title: Class activation map of an FCA case
dataset: default
seeds: 1
method: clue-ai
reference: CLUE-AI  # the row every other row is compared with (paired test, Holm)
variants:
  - {label: CLUE-AI, params: {}}
outputs:
  - {kind: gradcam, name: gradcam_fca, target_class: FCA, paper: gradcam}
