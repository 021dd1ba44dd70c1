"""The mask + NOCS regressor: a torchvision ResNet34 (or ResNet18) encoder and a four-stage upsampling decoder.

Input: (B, 3, S, S) float RGB crops normalised with ImageNet statistics (see :func:`normalise`).
Output: mask logits (B, 1, S/2, S/2) and NOCS (B, 3, S/2, S/2) in [0, 1] (sigmoid). The encoder
reduces by 32 (layer4 at S/32); four decoder stages (x2 bilinear upsampling, concatenation with the
encoder feature of that resolution, two 3x3 conv + BN + ReLU) bring it back to S/2, the resolution of
the stem's features, which are the last skip connection.

ImageNet weights are optional and only ever read from a local file (``pretrained_path``); everything
works from scratch.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from nerfpose.errors import InputError

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def normalise(rgb_uint8_or_float: torch.Tensor) -> torch.Tensor:
    """(B, 3, H, W) RGB in [0, 255] (uint8 or float) -> ImageNet-normalised float32."""
    x = rgb_uint8_or_float.float() / 255.0
    mean = torch.tensor(IMAGENET_MEAN, device=x.device).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, device=x.device).view(1, 3, 1, 1)
    return (x - mean) / std


class _Up(nn.Module):
    def __init__(self, c_in: int, c_skip: int, c_out: int) -> None:
        super().__init__()
        self.conv = nn.Sequential(
            nn.Conv2d(c_in + c_skip, c_out, 3, padding=1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True),
            nn.Conv2d(c_out, c_out, 3, padding=1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True),
        )

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        x = nn.functional.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
        return self.conv(torch.cat([x, skip], dim=1))


BACKBONES = ("resnet34", "resnet18")
"""Encoders: the paper's ResNet34, or ResNet18 (the same widths, half the blocks: a lighter option)."""
DEFAULT_DECODER = (256, 128, 64, 64)


class PoseRegressor(nn.Module):
    """ResNet encoder + 4 upsampling stages with skips + mask (1 ch) and NOCS (3 ch) heads.

    Args:
        pretrained_path: optional local file with torchvision ImageNet weights of ``backbone``.
        decoder_channels: channels of the four decoder stages.
        backbone: one of :data:`BACKBONES` (both have encoder widths 64, 128, 256, 512).
    """

    def __init__(self, pretrained_path: str | None = None,
                 decoder_channels: tuple[int, int, int, int] = DEFAULT_DECODER, backbone: str = "resnet34") -> None:
        super().__init__()
        import torchvision.models as tvm

        if backbone not in BACKBONES:
            raise InputError(f"unknown backbone {backbone!r} (known: {', '.join(BACKBONES)})", field="backbone")
        if len(decoder_channels) != 4 or min(decoder_channels) < 1:
            raise InputError(f"decoder channels must be 4 positive numbers, got {decoder_channels}",
                             field="decoder_channels")
        self.arch = {"backbone": backbone, "decoder_channels": [int(c) for c in decoder_channels]}
        enc = getattr(tvm, backbone)(weights=None)
        if pretrained_path:
            p = Path(pretrained_path)
            if not p.is_file():
                raise InputError("pretrained weights file not found", file=p)
            state = torch.load(p, map_location="cpu", weights_only=True)
            missing, unexpected = enc.load_state_dict(state, strict=False)
            if len(missing) > 10:
                raise InputError(f"not {backbone.replace('resnet', 'ResNet')} weights ({len(missing)} missing keys)", file=p)
        self.stem = nn.Sequential(enc.conv1, enc.bn1, enc.relu)  # S/2, 64
        self.pool = enc.maxpool
        self.layer1, self.layer2, self.layer3, self.layer4 = enc.layer1, enc.layer2, enc.layer3, enc.layer4
        c1, c2, c3, c4 = decoder_channels
        self.up1 = _Up(512, 256, c1)  # -> S/16
        self.up2 = _Up(c1, 128, c2)  # -> S/8
        self.up3 = _Up(c2, 64, c3)  # -> S/4
        self.up4 = _Up(c3, 64, c4)  # -> S/2
        self.head = nn.Conv2d(c4, 4, 1)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, 3, S, S) normalised RGB -> (mask logits (B, 1, S/2, S/2), NOCS (B, 3, S/2, S/2))."""
        s0 = self.stem(x)
        s1 = self.layer1(self.pool(s0))
        s2 = self.layer2(s1)
        s3 = self.layer3(s2)
        s4 = self.layer4(s3)
        y = self.up1(s4, s3)
        y = self.up2(y, s2)
        y = self.up3(y, s1)
        y = self.up4(y, s0)
        out = self.head(y).float()
        return out[:, :1], torch.sigmoid(out[:, 1:])

