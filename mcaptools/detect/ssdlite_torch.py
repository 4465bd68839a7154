"""The bundled detector's network in torch: the source of truth of its layers.

`SSDLiteNet` follows the graph layer by layer (`mcaptools.detect.ssdlite` has the layout and
the steps around it); `load_net` fills it with the converted weights. The onnxruntime engine
runs `weights/ssdlite_person.onnx`, exported from this module by tools/export_ssdlite_onnx.py
(its tensors are read from the same safetensors file). Imported only by the torch engine and
the tools (it imports torch).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional

from mcaptools.detect.ssdlite import (
    ANCHORS_KEY,
    BOX_CODE,
    FEATURE_CHANNELS,
    FIRST_FEATURE_BLOCK,
    GRAPH,
    WEIGHTS_PATH,
    BlockSpec,
    ConvSpec,
    backbone_blocks,
    conv_1_spec,
    extra_layer_specs,
    head_specs,
    read_safetensors,
    same_padding,
    stem_spec,
)
from mcaptools.errors import UsageError


class Conv(nn.Module):
    """A convolution with TF 'SAME' padding, bias (folded batch norm) and optional ReLU6."""

    def __init__(self, spec: ConvSpec) -> None:
        super().__init__()
        self.spec = spec
        groups = spec.in_ch if spec.kind == "depthwise" else 1
        # Stride 1 pads symmetrically (odd kernels); stride 2 pads in forward, where the input
        # size decides whether the padding is asymmetric.
        padding = spec.kernel // 2 if spec.stride == 1 else 0
        self.conv = nn.Conv2d(
            spec.in_ch, spec.out_ch, spec.kernel, spec.stride, padding, groups=groups
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.spec.stride == 1:
            x = self.conv(x)
        else:
            top, bottom = same_padding(x.shape[2], self.spec.kernel, self.spec.stride)
            left, right = same_padding(x.shape[3], self.spec.kernel, self.spec.stride)
            # Where TF pads one pixel more after than before (even sizes), a kernel grown by a
            # zero row/column in front, padded symmetrically by `after`, computes the same
            # without copying the input (a padded copy costs more than the convolution).
            weight = functional.pad(self.conv.weight, (right - left, 0, bottom - top, 0))
            x = functional.conv2d(
                x, weight, self.conv.bias, self.spec.stride, (bottom, right), 1, self.conv.groups
            )
        # In place: a fresh tensor per activation costs page faults at batch size 4.
        return functional.relu6(x, inplace=True) if self.spec.relu6 else x


class InvertedResidual(nn.Module):
    def __init__(self, spec: BlockSpec) -> None:
        super().__init__()
        self.spec = spec
        self.expand = Conv(spec.expand) if spec.expand else None
        self.depthwise = Conv(spec.depthwise)
        self.project = Conv(spec.project)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(block output, expansion output)."""
        expanded = self.expand(x) if self.expand else x
        out = self.project(self.depthwise(expanded))
        if self.spec.residual:
            out += x
        return out, expanded


class SSDLiteNet(nn.Module):
    """Image (B, 3, 300, 300) in [-1, 1] -> box encodings (B, 1917, 4) and logits (B, 1917, 2)."""

    def __init__(self) -> None:
        super().__init__()
        self.stem = Conv(stem_spec())
        self.blocks = nn.ModuleList(InvertedResidual(b) for b in backbone_blocks())
        self.conv_1 = Conv(conv_1_spec())
        self.extras = nn.ModuleList(
            nn.Sequential(*(Conv(s) for s in layer)) for layer in extra_layer_specs()
        )
        n = len(FEATURE_CHANNELS)
        self.box_heads = nn.ModuleList(
            nn.Sequential(*(Conv(s) for s in head_specs(i, "BoxEncodingPredictor")))
            for i in range(n)
        )
        self.class_heads = nn.ModuleList(
            nn.Sequential(*(Conv(s) for s in head_specs(i, "ClassPredictor"))) for i in range(n)
        )

    def convs(self) -> Iterator[Conv]:
        return (m for m in self.modules() if isinstance(m, Conv))

    def features(self, x: torch.Tensor) -> list[torch.Tensor]:
        x = self.stem(x)
        maps = []
        for index, block in enumerate(self.blocks):
            x, expanded = block(x)
            if index == FIRST_FEATURE_BLOCK:
                maps.append(expanded)
        x = self.conv_1(x)
        maps.append(x)
        for extra in self.extras:
            x = extra(x)
            maps.append(x)
        return maps

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        boxes, logits = [], []
        for fmap, box_head, class_head in zip(
            self.features(x), self.box_heads, self.class_heads, strict=True
        ):
            # NHWC order, as the graph's Reshape: (y, x, anchor) per map.
            boxes.append(box_head(fmap).permute(0, 2, 3, 1).reshape(x.shape[0], -1, BOX_CODE))
            logits.append(
                class_head(fmap).permute(0, 2, 3, 1).reshape(x.shape[0], -1, GRAPH.num_classes)
            )
        return torch.cat(boxes, 1), torch.cat(logits, 1)


def load_net(path: Path = WEIGHTS_PATH) -> tuple[SSDLiteNet, np.ndarray]:
    """The network with the converted weights, and the graph's anchors (N, 4)."""
    if not path.is_file():
        raise UsageError(
            f"SSDLite weights not found at {path}; reinstall mcaptools, or regenerate them "
            "with tools/convert_ssdlite.py"
        )
    tensors, _ = read_safetensors(path)
    net = SSDLiteNet()
    state = state_keys(net)
    unused = set(tensors) - set(state.values()) - {ANCHORS_KEY}
    missing = set(state.values()) - set(tensors)
    try:
        if unused or missing:
            raise ValueError(f"missing {sorted(missing)[:3]}, unused {sorted(unused)[:3]}")
        net.load_state_dict({k: torch.from_numpy(tensors[v]) for k, v in state.items()})
    except (ValueError, RuntimeError) as err:
        raise UsageError(
            f"{path} does not fit the network ({err}); regenerate it with tools/convert_ssdlite.py"
        ) from err
    return net.eval(), tensors[ANCHORS_KEY]


def state_keys(net: SSDLiteNet) -> dict[str, str]:
    """The net's state-dict names -> the weights file's tensor names ("<TF scope>/weights")."""
    state = {}
    for module_name, module in net.named_modules():
        if isinstance(module, Conv):
            for key, param in (("weights", "weight"), ("biases", "bias")):
                state[f"{module_name}.conv.{param}"] = f"{module.spec.scope}/{key}"
    return state
