"""The compact depth network: a small U-Net from event frame to metric depth.

The paper's network is "architecturally similar to AsterNav's": an encoder-decoder CNN
whose context spans a few dot spacings, since the depth cue (the size and shape of each
blurred dot) is sparse and the map it yields is dense. Here:

- input normalisation ``log1p(count / count_scale)`` is the first layer, so an exported
  model takes raw event counts;
- each level is ``convs_per_level`` x (3x3 conv, batch norm, ReLU); a 2x2 max pool
  (ceil mode, any frame size) steps down, bilinear upsampling to the skip's size steps
  up, and skips are concatenated;
- the output is ``min_depth + (max_depth - min_depth) * sigmoid(logit)``: the depth
  range is part of the model, not an unbounded regression.

Example:
    >>> import torch
    >>> from optisim.train.config import ModelConfig
    >>> net = DepthNet(ModelConfig(widths=(8, 16, 32))).eval()
    >>> depth = net(torch.zeros(1, 1, 45, 80))
    >>> tuple(depth.shape), bool(((depth >= 0.3) & (depth <= 3.0)).all())
    ((1, 1, 45, 80), True)
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .config import ModelConfig


class ConvBlock(nn.Sequential):
    """``n`` x (3x3 convolution, batch norm, ReLU); the first may be strided."""

    def __init__(self, in_channels: int, out_channels: int, n: int, stride: int = 1) -> None:
        layers: list[nn.Module] = []
        for k in range(n):
            layers += [
                nn.Conv2d(in_channels if k == 0 else out_channels, out_channels, 3,
                          stride=stride if k == 0 else 1, padding=1, bias=False),
                nn.BatchNorm2d(out_channels),
                nn.ReLU(inplace=True),
            ]
        super().__init__(*layers)


class DepthNet(nn.Module):
    """Event frame (N, C, H, W) of counts -> depth (N, 1, H, W) in metres, for any H, W."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        w, n = config.widths, config.convs_per_level
        self.stem = ConvBlock(config.in_channels, w[0], n, stride=config.stem_stride)
        self.encoder = nn.ModuleList(ConvBlock(w[i - 1], w[i], n) for i in range(1, len(w)))
        self.decoder = nn.ModuleList(ConvBlock(w[i + 1] + w[i], w[i], n) for i in reversed(range(len(w) - 1)))
        self.head = nn.Conv2d(w[0], 1, 1)

    def normalise(self, event_frame: torch.Tensor) -> torch.Tensor:
        """log1p of the (non-negative) counts over ``count_scale``."""
        return torch.log1p(event_frame.clamp_min(0) / self.config.count_scale)

    def forward(self, event_frame: torch.Tensor) -> torch.Tensor:
        skips = [self.stem(self.normalise(event_frame))]
        for block in self.encoder:
            skips.append(block(F.max_pool2d(skips[-1], 2, ceil_mode=True)))
        x = skips.pop()
        for block in self.decoder:
            skip = skips.pop()
            up = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            x = block(torch.cat([skip, up], dim=1))
        logit = self.head(x)
        if self.config.stem_stride != 1:
            logit = F.interpolate(logit, size=event_frame.shape[-2:], mode="bilinear", align_corners=False)
        lo, hi = self.config.min_depth, self.config.max_depth
        return lo + (hi - lo) * torch.sigmoid(logit.float())


def count_parameters(model: nn.Module) -> int:
    """Trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
