"""YOLOv3-family detector in PyTorch: selectable backbone, YOLOv3 heads (3 anchors per scale).

Two backbones share one head design (training and export only; the runtime uses the ONNX
export through onnxruntime, never torch):

* ``tiny`` (the shipped default): a narrow YOLOv3-tiny sized for a 2-core CPU. Each
  YOLOv3-tiny "3x3 conv + 2x2 max-pool" stage is a stride-2 3x3 conv (same down-sampling, a
  quarter of the full-resolution work), widths are a fraction of YOLOv3-tiny's, and a third
  head at stride 8 is added (as in yolov3-tiny-3l) because the targets are small.
* ``darknet53``: the full YOLOv3 backbone (Darknet-53 residual stages, widths 32..1024).

Heads follow YOLOv3: the stride-32 feature goes through a conv set to its head; a 1x1
reduction is up-sampled x2 and concatenated with the stride-16 feature for the next head,
and again for stride 8. Each head is a 1x1 conv to ``3 * (5 + n_classes)`` channels laid
out per anchor as (tx, ty, tw, th, objectness, class logits...).

Output: a list of three raw tensors, strides (8, 16, 32), each (N, 3*(5+C), H/s, W/s).
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["STRIDES", "YoloV3", "build_model"]

STRIDES = (8, 16, 32)


def conv_bn(cin: int, cout: int, k: int = 3, s: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, k, s, k // 2, bias=False), nn.BatchNorm2d(cout),
                         nn.LeakyReLU(0.1, inplace=True))


class TinyBackbone(nn.Module):
    """Narrow YOLOv3-tiny: stride-2 convs instead of conv + max-pool; features at /8, /16, /32."""

    def __init__(self, widths=(16, 32, 48, 64, 128, 192)):
        super().__init__()
        w1, w2, w3, w4, w5, w6 = widths
        self.stem = nn.Sequential(conv_bn(3, w1, 3, 2), conv_bn(w1, w2, 3, 2), conv_bn(w2, w3, 3, 2),
                                  conv_bn(w3, w3, 3))
        self.s16 = nn.Sequential(conv_bn(w3, w4, 3, 2), conv_bn(w4, w5, 3))
        self.s32 = nn.Sequential(conv_bn(w5, w5, 3, 2), conv_bn(w5, w6, 3))
        self.out_channels = (w3, w5, w6)

    def forward(self, x):
        f8 = self.stem(x)
        f16 = self.s16(f8)
        return f8, f16, self.s32(f16)


class _Residual(nn.Module):
    def __init__(self, c: int):
        super().__init__()
        self.body = nn.Sequential(conv_bn(c, c // 2, 1), conv_bn(c // 2, c, 3))

    def forward(self, x):
        return x + self.body(x)


class Darknet53(nn.Module):
    """The YOLOv3 backbone: 52 convs in residual stages (1, 2, 8, 8, 4); features at /8, /16, /32."""

    def __init__(self):
        super().__init__()

        def stage(cin, cout, n):
            return nn.Sequential(conv_bn(cin, cout, 3, 2), *[_Residual(cout) for _ in range(n)])

        self.stem = nn.Sequential(conv_bn(3, 32, 3), stage(32, 64, 1), stage(64, 128, 2), stage(128, 256, 8))
        self.s16 = stage(256, 512, 8)
        self.s32 = stage(512, 1024, 4)
        self.out_channels = (256, 512, 1024)

    def forward(self, x):
        f8 = self.stem(x)
        f16 = self.s16(f8)
        return f8, f16, self.s32(f16)


class YoloV3(nn.Module):
    """Backbone + YOLOv3 heads at strides 8, 16, 32 (3 anchors each)."""

    def __init__(self, n_classes: int = 3, backbone: str = "tiny", widths=None):
        super().__init__()
        self.n_classes = n_classes
        self.backbone_name = backbone
        if backbone == "tiny":
            self.backbone = TinyBackbone(widths) if widths else TinyBackbone()
            full = False
        elif backbone == "darknet53":
            self.backbone = Darknet53()
            full = True
        else:
            raise ValueError(f"unknown backbone {backbone!r} (tiny, darknet53)")
        c8, c16, c32 = self.backbone.out_channels
        no = 3 * (5 + n_classes)
        if full:  # YOLOv3's five-conv sets
            def cset(cin, c):
                return nn.Sequential(conv_bn(cin, c, 1), conv_bn(c, 2 * c, 3), conv_bn(2 * c, c, 1),
                                     conv_bn(c, 2 * c, 3), conv_bn(2 * c, c, 1))
            h32, h16, h8 = 512, 256, 128
        else:  # YOLOv3-tiny's single 1x1 before each head
            def cset(cin, c):
                return conv_bn(cin, c, 1)
            h32, h16, h8 = c32 // 2, c16 // 2, c8
        self.set32 = cset(c32, h32)
        self.out32 = nn.Sequential(conv_bn(h32, 2 * h32, 3), nn.Conv2d(2 * h32, no, 1))
        self.red32 = conv_bn(h32, h32 // 2, 1)
        self.set16 = cset(c16 + h32 // 2, h16)
        self.out16 = nn.Sequential(conv_bn(h16, 2 * h16, 3), nn.Conv2d(2 * h16, no, 1))
        r16 = h16 // 2 if full else c8  # tiny: concat width 2 * c8 (a multiple of 16 runs fast)
        self.red16 = conv_bn(h16, r16, 1)
        self.set8 = cset(c8 + r16, h8)
        self.out8 = nn.Sequential(conv_bn(h8, 2 * h8 if full else h8, 3), nn.Conv2d(2 * h8 if full else h8, no, 1))
        self.up = nn.Upsample(scale_factor=2, mode="nearest")
        self._init_bias()

    def _init_bias(self) -> None:
        # objectness prior ~1 % per anchor (focal-loss style start, stabilises early training)
        for head in (self.out8, self.out16, self.out32):
            conv = head[-1]
            b = conv.bias.detach().view(3, -1)
            b[:, 4] = -4.6
            conv.bias = nn.Parameter(b.view(-1))

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        f8, f16, f32 = self.backbone(x)
        p32 = self.set32(f32)
        y32 = self.out32(p32)
        p16 = self.set16(torch.cat([self.up(self.red32(p32)), f16], 1))
        y16 = self.out16(p16)
        p8 = self.set8(torch.cat([self.up(self.red16(p16)), f8], 1))
        y8 = self.out8(p8)
        return [y8, y16, y32]


def build_model(n_classes: int = 3, backbone: str = "tiny", widths=None) -> YoloV3:
    return YoloV3(n_classes, backbone, widths)
