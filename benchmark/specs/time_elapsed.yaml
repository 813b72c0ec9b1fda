# Same variants as feature_extraction; the paper's train column is the time of one training epoch
# (its text: "approximately 19 seconds ... to train for a single epoch"), with features extracted.
name: time_elapsed
order: 2
title: Time elapsed (s) during training and testing with different feature extraction techniques
dataset: default
seeds: 10
method: clue-ai
reference: VGG16  # the row every other row is compared with (paired test, Holm)
variants:
  - {label: ResNet18 w/ AP, params: {backbone: resnet18, pooling: avg}}
  - {label: ResNet18 w/o AP, params: {backbone: resnet18, pooling: none}}
  - {label: ResNet101 w/ AP, params: {backbone: resnet101, pooling: avg}}
  - {label: ResNet101 w/o AP, params: {backbone: resnet101, pooling: none}}
  - {label: AlexNet, params: {backbone: alexnet}}
  - {label: VGG16, params: {backbone: vgg16}}
  - {label: EfficientNet-Lite0, params: {backbone: efficientnet_lite0}}  # not in the paper: ImageNet weights everywhere
outputs:
  - {kind: table, name: time_elapsed, metrics: [train_seconds_per_epoch, test_seconds], paper: time_elapsed}
