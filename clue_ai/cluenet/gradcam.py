"""Grad-CAM of the backbone's last convolutional layer through the whole CLUE-AI model.

For one episode and one position in its sampled frame sequence, the chosen frame's image runs
live through the backbone (gradients flow), its feature vector replaces that position's cached
one, and the other frames' features and the audio/gripper inputs stay fixed; the class score is
the fused model's logit of the explained class. ``pytorch_grad_cam.GradCAM`` weighs the target
layer's channels by their mean gradient; the map is upsampled to the backbone's input. This module
knows the network and the trunk only (the method assembles the inputs), so it never imports the
method.
"""

from __future__ import annotations

import copy

import numpy as np
import torch
from pytorch_grad_cam import GradCAM
from pytorch_grad_cam.utils.model_targets import ClassifierOutputTarget
from torch import nn

from clue_ai.cluenet.network import ClueAINet
from clue_ai.features.backbones import Trunk


class _LiveFrameModel(nn.Module):
    """Image ``[1, 3, S, S]`` → fused logits, with every other input of the episode held fixed."""

    def __init__(self, trunk: nn.Module, net: ClueAINet, inputs: dict[str, torch.Tensor], position: int):
        super().__init__()
        self.trunk = trunk
        self.net = net
        self.inputs = inputs
        self.position = position

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        frames = self.inputs["frames"]
        if torch.is_grad_enabled() and not image.requires_grad:
            image = image.detach().requires_grad_()  # the trunk is frozen: this gives its activations a graph
        live = self.trunk(image)[:, None, :]
        spliced = torch.cat([frames[:, : self.position], live, frames[:, self.position + 1 :]], dim=1)
        logits, _ = self.net(**{**self.inputs, "frames": spliced})
        return logits


def _differentiable(trunk: nn.Module) -> nn.Module:
    """A copy of the frozen trunk whose ReLUs are not in place (Grad-CAM's hooks need the activations)."""
    clone = copy.deepcopy(trunk)
    for module in clone.modules():
        if isinstance(module, nn.ReLU):
            module.inplace = False
    return clone.eval()


def gradcam(
    net: ClueAINet, trunk: Trunk, inputs: dict[str, torch.Tensor], position: int, image: np.ndarray, target: int
) -> np.ndarray:
    """The class activation map (float32 ``[S, S]`` in [0, 1]) of ``image`` — the frame at ``position``
    of the one-episode batch ``inputs`` — for class index ``target``."""
    net.eval()
    model = _LiveFrameModel(_differentiable(trunk), net, inputs, position)
    tensor = torch.from_numpy(trunk.prepare(image[None])).to(inputs["frames"].device)
    cam = GradCAM(model=model, target_layers=[model.trunk.gradcam_layer])
    try:
        heatmap = cam(input_tensor=tensor, targets=[ClassifierOutputTarget(target)])[0]
    finally:
        cam.activations_and_grads.release()
        model.zero_grad(set_to_none=True)  # leave no gradients on the fitted network
    return heatmap.astype(np.float32)
