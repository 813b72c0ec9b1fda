name: feature_extraction
order: 1
title: Performance evaluation of different feature extraction methods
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
  - {kind: table, name: feature_extraction, metrics: [precision, recall, f1], paper: feature_extraction}
  - kind: confusion
    name: confusion_matrices
    paper: confusion_matrices
    variants: [ResNet18 w/ AP, ResNet101 w/ AP, AlexNet, VGG16]
