"""ResNet backbones (He et al., 2016) written with torchvision's module names (conv1, bn1,
layer1..4, downsample.0/1, fc), so an ImageNet checkpoint a user has loads with
``load_state_dict``; torchvision itself is not a dependency."""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from ..errors import GloProError


class BasicBlock(nn.Module):
    expansion = 1

    def __init__(self, c_in: int, c: int, stride: int = 1, downsample: nn.Module | None = None):
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(c)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(c, c, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(c)
        self.downsample = downsample

    def forward(self, x):
        idt = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        return self.relu(self.bn2(self.conv2(out)) + idt)


class Bottleneck(nn.Module):
    expansion = 4

    def __init__(self, c_in: int, c: int, stride: int = 1, downsample: nn.Module | None = None):
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(c)
        self.conv2 = nn.Conv2d(c, c, 3, stride, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(c)
        self.conv3 = nn.Conv2d(c, c * 4, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(c * 4)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x):
        idt = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        return self.relu(self.bn3(self.conv3(out)) + idt)


_LAYOUT = {18: (BasicBlock, (2, 2, 2, 2)), 34: (BasicBlock, (3, 4, 6, 3)), 50: (Bottleneck, (3, 4, 6, 3))}


class ResNet(nn.Module):
    """ResNet-18/34/50 trunk; ``forward`` returns the pooled features (B, feature_dim)."""

    def __init__(self, depth: int = 18):
        super().__init__()
        if depth not in _LAYOUT:
            raise ValueError(f"ResNet depth must be 18, 34 or 50, got {depth}")
        block, counts = _LAYOUT[depth]
        self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        c_in = 64
        for i, (c, n) in enumerate(zip((64, 128, 256, 512), counts)):
            layers = []
            for j in range(n):
                stride = 2 if (j == 0 and i > 0) else 1
                down = None
                if j == 0 and (stride != 1 or c_in != c * block.expansion):
                    down = nn.Sequential(
                        nn.Conv2d(c_in, c * block.expansion, 1, stride, bias=False), nn.BatchNorm2d(c * block.expansion)
                    )
                layers.append(block(c_in, c, stride, down))
                c_in = c * block.expansion
            setattr(self, f"layer{i + 1}", nn.Sequential(*layers))
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.feature_dim = c_in

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        return torch.flatten(self.avgpool(x), 1)

    def load_imagenet(self, path: str | Path) -> None:
        """Load a torchvision-layout ImageNet checkpoint (its ``fc`` is ignored)."""
        try:
            sd = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:
            raise GloProError(f"not a loadable checkpoint ({e})", path) from None
        sd = sd.get("state_dict", sd) if isinstance(sd, dict) else sd
        sd = {k: v for k, v in sd.items() if not k.startswith("fc.")}
        missing, unexpected = self.load_state_dict(sd, strict=False)
        if missing or unexpected:
            raise GloProError(f"checkpoint does not match ResNet: missing {missing[:3]}, unexpected {unexpected[:3]}", path)
