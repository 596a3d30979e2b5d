"""Tiny ONNX label models with the real models' signatures and outputs whose right answer is known.

A colour rule for Sapiens segmentation, a fixed frontal-sphere normal map in Sapiens' convention, an exact
copy of the inputs for WAFT's flow (pad/crop, RGB order), and the exporter that writes them.
"""

import warnings

import numpy as np
import torch


def export(module, args, path, in_names, out_names, dynamic=("batch",)):
    """torch.onnx.export with the TorchScript exporter (onnxscript is not installed)."""
    axes = {}
    for n in in_names + out_names:
        axes[n] = {0: "batch"} if dynamic == ("batch",) else {0: "batch", 2: "h", 3: "w"}
    if dynamic == ():
        axes = None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(module.eval(), args, str(path), input_names=in_names, output_names=out_names,
                          dynamic_axes=axes, dynamo=False, opset_version=17)  # fmt: skip
    return path


class ColourSeg(torch.nn.Module):
    """Sapiens-like seg: requires 1024x768 input; class 1 logit = normalised R, background 0."""

    def __init__(self, classes=28):
        super().__init__()
        self.classes = classes

    def forward(self, x):
        x = x.reshape(x.shape[0], 3, 1024, 768)  # fails unless fed at the Sapiens size
        r = torch.nn.functional.avg_pool2d(x[:, :1], 2)  # [B,1,512,384]
        return torch.cat([torch.zeros_like(r), r] + [r * 0 - 10.0] * (self.classes - 2), 1)


def sphere_sapiens(h=512, w=384, radius=150.0):
    """A frontal sphere ('face') in Sapiens' convention (x right, y up, z toward camera) [3,h,w]."""
    v, u = np.mgrid[:h, :w].astype(np.float32) + 0.5
    x, y = (u - w / 2) / radius, -(v - h / 2) / radius  # y up
    inside = x * x + y * y < 1
    z = np.sqrt(np.clip(1 - x * x - y * y, 0, 1))
    n = np.stack([np.where(inside, x, 0), np.where(inside, y, 0), np.where(inside, z, 1)])
    return n.astype(np.float32)


class FrontalNormals(torch.nn.Module):
    """Static 1024x768 input, output the fixed Sapiens-convention sphere map x5 (unnormalised)."""

    def __init__(self):
        super().__init__()
        self.register_buffer("n", torch.from_numpy(sphere_sapiens()) * 5.0)

    def forward(self, x):
        return self.n[None] + 0.0 * x[:, :1, ::2, ::2]


class CopyFlow(torch.nn.Module):
    """WAFT-like: needs H, W multiples of 112; outputs [zeros, flow=(image1.R, image2.G)], info."""

    def forward(self, a, b):
        s = a.shape
        check = a.reshape(s[0], 3, s[2] // 112, 112, s[3] // 112, 112).sum() * 0.0
        f = torch.cat([a[:, :1], b[:, 1:2]], 1) + check
        return f * 0.0, f, torch.cat([f, f], 1)
