"""PyTorch reference of the I2UV-HandNet network as fixed by docs/conventions.md section 2.

The module's ``state_dict()`` keys are the weight names of the i2uv safetensors format:

  encoder.*                      torchvision-style ResNet keys (no fc)
  lateral.{1..5}.{weight,bias}
  decoder.up.{4..0}.conv.weight,  decoder.up.{i}.bn.{weight,bias,running_mean,running_var}
  decoder.fuse.{3..0}.conv.weight, decoder.fuse.{i}.bn.*
  decoder.head.{4..0}.{weight,bias}
  srnet.conv{1,2,3}.{weight,bias}

The ResNet is written here (not imported from torchvision) so that its base width is a
parameter (``backbone_width``; 64 is torchvision's, the test fixtures use 8). With width 64 the
keys and shapes are exactly torchvision's resnet18/34/50 (v1.5) minus ``fc``.

Metadata written with the weights (all strings):
  format=i2uv, backbone, backbone_width (extension: test-only widths), input_size,
  encoder_widths, decoder_widths, sr_widths (comma-separated ints), sr_residual (true/false),
  template (``none`` for untrained random weights).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F

BN_EPS = 1e-5

# ----------------------------------------------------------------------------------------------
# Configuration
# ----------------------------------------------------------------------------------------------

BACKBONES = {
    # name: (block kind, blocks per layer)
    "resnet18": ("basic", (2, 2, 2, 2)),
    "resnet34": ("basic", (3, 4, 6, 3)),
    "resnet50": ("bottleneck", (3, 4, 6, 3)),
}


@dataclass(frozen=True)
class I2UVConfig:
    backbone: str = "resnet18"
    input_size: int = 128
    encoder_widths: Tuple[int, ...] = (16, 32, 64, 128, 256)  # E^1..E^5
    decoder_widths: Tuple[int, ...] = (8, 16, 32, 64, 128)  # D[0]..D[4]
    sr_widths: Tuple[int, ...] = (32, 16)  # SRNet w1, w2
    sr_residual: bool = True
    backbone_width: int = 64  # ResNet base width (torchvision = 64)
    template: str = "none"

    def __post_init__(self):
        if self.backbone not in BACKBONES:
            raise ValueError(f"unknown backbone {self.backbone!r}; expected one of {sorted(BACKBONES)}")
        if self.input_size <= 0 or self.input_size % 32 != 0:
            raise ValueError(f"input_size must be a positive multiple of 32, got {self.input_size}")
        if len(self.encoder_widths) != 5:
            raise ValueError(f"encoder_widths needs 5 entries, got {self.encoder_widths}")
        if len(self.decoder_widths) != 5:
            raise ValueError(f"decoder_widths needs 5 entries, got {self.decoder_widths}")
        if len(self.sr_widths) != 2:
            raise ValueError(f"sr_widths needs 2 entries, got {self.sr_widths}")
        if self.backbone_width <= 0:
            raise ValueError("backbone_width must be positive")

    def replace(self, **kw) -> "I2UVConfig":
        return dataclasses.replace(self, **kw)

    @property
    def expansion(self) -> int:
        return 4 if BACKBONES[self.backbone][0] == "bottleneck" else 1

    def tap_channels(self) -> List[int]:
        """Channels of C1..C5."""
        b, e = self.backbone_width, self.expansion
        return [b, b * e, 2 * b * e, 4 * b * e, 8 * b * e]

    # -- metadata ------------------------------------------------------------------------------
    def to_metadata(self) -> Dict[str, str]:
        j = lambda xs: ",".join(str(int(x)) for x in xs)  # noqa: E731
        return {
            "format": "i2uv",
            "backbone": self.backbone,
            "backbone_width": str(int(self.backbone_width)),
            "input_size": str(int(self.input_size)),
            "encoder_widths": j(self.encoder_widths),
            "decoder_widths": j(self.decoder_widths),
            "sr_widths": j(self.sr_widths),
            "sr_residual": "true" if self.sr_residual else "false",
            "template": self.template,
        }

    @staticmethod
    def from_metadata(md: Optional[Dict[str, str]]) -> "I2UVConfig":
        if not md:
            raise ValueError("weights file has no __metadata__")
        if md.get("format") != "i2uv":
            raise ValueError(f"__metadata__ format is {md.get('format')!r}, expected 'i2uv'")

        def ints(key: str) -> Tuple[int, ...]:
            if key not in md:
                raise ValueError(f"__metadata__ lacks {key!r}")
            return tuple(int(t) for t in md[key].split(",") if t.strip() != "")

        for key in ("backbone", "input_size"):
            if key not in md:
                raise ValueError(f"__metadata__ lacks {key!r}")
        res = md.get("sr_residual", "true").strip().lower()
        if res not in ("true", "false"):
            raise ValueError(f"__metadata__ sr_residual must be true/false, got {res!r}")
        return I2UVConfig(
            backbone=md["backbone"],
            input_size=int(md["input_size"]),
            encoder_widths=ints("encoder_widths"),
            decoder_widths=ints("decoder_widths"),
            sr_widths=ints("sr_widths"),
            sr_residual=(res == "true"),
            backbone_width=int(md.get("backbone_width", "64")),
            template=md.get("template", "none"),
        )


CONFIGS: Dict[str, I2UVConfig] = {
    "paper": I2UVConfig(
        backbone="resnet50", input_size=256,
        encoder_widths=(64, 128, 256, 512, 1024), decoder_widths=(32, 64, 128, 256, 512),
        sr_widths=(64, 32), backbone_width=64,
    ),
    "small": I2UVConfig(
        backbone="resnet18", input_size=128,
        encoder_widths=(16, 32, 64, 128, 256), decoder_widths=(8, 16, 32, 64, 128),
        sr_widths=(32, 16), backbone_width=64,
    ),
    # test-only configurations (parity fixtures)
    "tiny18": I2UVConfig(
        backbone="resnet18", input_size=64,
        encoder_widths=(8, 16, 32, 64, 128), decoder_widths=(4, 8, 16, 32, 64),
        sr_widths=(8, 4), backbone_width=8,
    ),
    "tiny50": I2UVConfig(
        backbone="resnet50", input_size=64,
        encoder_widths=(8, 16, 32, 64, 128), decoder_widths=(4, 8, 16, 32, 64),
        sr_widths=(8, 4), backbone_width=8,
    ),
}


def get_config(name: str) -> I2UVConfig:
    if name not in CONFIGS:
        raise KeyError(f"unknown config {name!r}; known: {sorted(CONFIGS)}")
    return CONFIGS[name]


# ----------------------------------------------------------------------------------------------
# ResNet backbone (torchvision key layout, configurable base width)
# ----------------------------------------------------------------------------------------------

def _conv3x3(cin: int, cout: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False)


def _conv1x1(cin: int, cout: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, 1, stride=stride, bias=False)


def _bn(c: int) -> nn.BatchNorm2d:
    return nn.BatchNorm2d(c, eps=BN_EPS)


class BasicBlock(nn.Module):
    expansion = 1

    def __init__(self, cin: int, planes: int, stride: int = 1, downsample: Optional[nn.Module] = None):
        super().__init__()
        self.conv1 = _conv3x3(cin, planes, stride)
        self.bn1 = _bn(planes)
        self.conv2 = _conv3x3(planes, planes)
        self.bn2 = _bn(planes)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = F.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        idt = x if self.downsample is None else self.downsample(x)
        return F.relu(out + idt)


class Bottleneck(nn.Module):
    """ResNet v1.5 bottleneck: the stride sits on the 3x3 conv."""

    expansion = 4

    def __init__(self, cin: int, planes: int, stride: int = 1, downsample: Optional[nn.Module] = None):
        super().__init__()
        self.conv1 = _conv1x1(cin, planes)
        self.bn1 = _bn(planes)
        self.conv2 = _conv3x3(planes, planes, stride)
        self.bn2 = _bn(planes)
        self.conv3 = _conv1x1(planes, planes * 4)
        self.bn3 = _bn(planes * 4)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = F.relu(self.bn1(self.conv1(x)))
        out = F.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        idt = x if self.downsample is None else self.downsample(x)
        return F.relu(out + idt)


class ResNetEncoder(nn.Module):
    """Returns the taps C1 (relu(bn1(conv1 x)), S/2) and C2..C5 (layer1..layer4, S/4..S/32)."""

    def __init__(self, backbone: str, base: int = 64):
        super().__init__()
        kind, blocks = BACKBONES[backbone]
        block = Bottleneck if kind == "bottleneck" else BasicBlock
        self.conv1 = nn.Conv2d(3, base, 7, stride=2, padding=3, bias=False)
        self.bn1 = _bn(base)
        self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
        self._cin = base
        self.layer1 = self._make_layer(block, base, blocks[0], 1)
        self.layer2 = self._make_layer(block, base * 2, blocks[1], 2)
        self.layer3 = self._make_layer(block, base * 4, blocks[2], 2)
        self.layer4 = self._make_layer(block, base * 8, blocks[3], 2)
        for m in self.modules():  # torchvision's init
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def _make_layer(self, block, planes: int, n: int, stride: int) -> nn.Sequential:
        down = None
        if stride != 1 or self._cin != planes * block.expansion:
            down = nn.Sequential(_conv1x1(self._cin, planes * block.expansion, stride),
                                 _bn(planes * block.expansion))
        layers = [block(self._cin, planes, stride, down)]
        self._cin = planes * block.expansion
        for _ in range(1, n):
            layers.append(block(self._cin, planes))
        return nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> List[torch.Tensor]:
        c1 = F.relu(self.bn1(self.conv1(x)))
        c2 = self.layer1(self.maxpool(c1))
        c3 = self.layer2(c2)
        c4 = self.layer3(c3)
        c5 = self.layer4(c4)
        return [c1, c2, c3, c4, c5]


# ----------------------------------------------------------------------------------------------
# Decoder (AffineNet expansive path) and SRNet
# ----------------------------------------------------------------------------------------------

class ConvBNReLU(nn.Module):
    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, 3, padding=1, bias=False)
        self.bn = _bn(cout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.bn(self.conv(x)))


def up2(x: torch.Tensor) -> torch.Tensor:
    """Bilinear x2, align_corners=True."""
    return F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=True)


def affine_sample(feat: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """GridSample of `feat` at the UV map's (x, y) = channels 0, 1 in [0,1]."""
    grid = (2.0 * uv[:, :2] - 1.0).permute(0, 2, 3, 1)
    return F.grid_sample(feat, grid, mode="bilinear", padding_mode="zeros", align_corners=True)


class Decoder(nn.Module):
    def __init__(self, E: Sequence[int], D: Sequence[int]):
        super().__init__()
        # ModuleDicts keyed "4".."0" give the keys decoder.up.4..., in that order.
        self.up = nn.ModuleDict()
        self.fuse = nn.ModuleDict()
        self.head = nn.ModuleDict()
        self.up["4"] = ConvBNReLU(E[4], D[4])
        self.head["4"] = nn.Conv2d(D[4], 3, 3, padding=1, bias=True)
        for i in (3, 2, 1, 0):
            self.up[str(i)] = ConvBNReLU(D[i + 1], D[i])
            self.fuse[str(i)] = ConvBNReLU(E[i] + D[i] + 3, D[i])
            self.head[str(i)] = nn.Conv2d(D[i], 3, 3, padding=1, bias=True)

    def forward(self, e: List[torch.Tensor]) -> Dict[str, torch.Tensor]:
        """`e` = [E^1..E^5]; returns {'uv4'..'uv0'}."""
        out: Dict[str, torch.Tensor] = {}
        d = self.up["4"](up2(e[4]))  # D^4 = D'^4, S/16
        uv = torch.sigmoid(self.head["4"](d))
        out["uv4"] = uv
        for i in (3, 2, 1, 0):
            a = up2(affine_sample(e[i], uv))  # A^i, width E[i] (= E^{i+1})
            di = self.up[str(i)](up2(d))  # D^i
            d = self.fuse[str(i)](torch.cat([a, di, up2(uv)], dim=1))  # D'^i
            uv = torch.sigmoid(self.head[str(i)](d))
            out[f"uv{i}"] = uv
        return out


class SRNet(nn.Module):
    def __init__(self, w1: int, w2: int, residual: bool = True):
        super().__init__()
        self.conv1 = nn.Conv2d(3, w1, 9, padding=4)
        self.conv2 = nn.Conv2d(w1, w2, 5, padding=2)
        self.conv3 = nn.Conv2d(w2, 3, 5, padding=2)
        self.residual = residual

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.conv3(F.relu(self.conv2(F.relu(self.conv1(x)))))
        return x + y if self.residual else y


class I2UVHandNet(nn.Module):
    def __init__(self, cfg: I2UVConfig):
        super().__init__()
        self.cfg = cfg
        E, D = cfg.encoder_widths, cfg.decoder_widths
        self.encoder = ResNetEncoder(cfg.backbone, cfg.backbone_width)
        taps = cfg.tap_channels()
        # keys lateral.1..lateral.5 (E^k from C_k)
        self.lateral = nn.ModuleDict(
            {str(k): nn.Conv2d(taps[k - 1], E[k - 1], 3, padding=1, bias=True) for k in range(1, 6)})
        self.decoder = Decoder(E, D)
        self.srnet = SRNet(cfg.sr_widths[0], cfg.sr_widths[1], cfg.sr_residual)

    def forward(self, image: torch.Tensor) -> Dict[str, torch.Tensor]:
        if image.dim() != 4 or image.shape[1] != 3 or image.shape[2] % 32 or image.shape[3] % 32:
            raise ValueError(f"image must be [N,3,H,W] with H,W multiples of 32, got {tuple(image.shape)}")
        c = self.encoder(image)
        e = [self.lateral[str(k)](c[k - 1]) for k in range(1, 6)]
        out = self.decoder(e)
        out["sr"] = self.srnet(out["uv0"])
        return out


OUTPUT_NAMES = ("uv4", "uv3", "uv2", "uv1", "uv0", "sr")


# ----------------------------------------------------------------------------------------------
# Weights file (safetensors + __metadata__)
# ----------------------------------------------------------------------------------------------

def export_state_dict(model: I2UVHandNet) -> Dict[str, torch.Tensor]:
    """state_dict without num_batches_tracked, as contiguous f32 CPU tensors."""
    return {k: v.detach().to(device="cpu", dtype=torch.float32).contiguous()
            for k, v in model.state_dict().items() if not k.endswith("num_batches_tracked")}


_ST_DTYPES = {torch.float32: "F32", torch.float16: "F16", torch.float64: "F64", torch.int64: "I64"}


def write_safetensors(path: str, tensors: Dict[str, torch.Tensor], metadata: Dict[str, str]) -> None:
    """Writes a safetensors file with a deterministic header (sorted keys, tensors in name order),
    so that regenerating a fixture gives identical bytes (safetensors' own writer orders the
    metadata at random).  Layout: u64 LE header length, JSON header padded with spaces to a
    multiple of 8, then the little-endian tensor data."""
    import json
    import struct

    header: Dict[str, object] = {"__metadata__": {k: str(metadata[k]) for k in sorted(metadata)}}
    blobs, off = [], 0
    for k in sorted(tensors):
        t = tensors[k].detach().cpu().contiguous()
        if t.dtype not in _ST_DTYPES:
            raise ValueError(f"{k}: unsupported dtype {t.dtype}")
        b = t.numpy().astype(t.numpy().dtype.newbyteorder("<"), copy=False).tobytes()
        header[k] = {"dtype": _ST_DTYPES[t.dtype], "shape": list(t.shape), "data_offsets": [off, off + len(b)]}
        blobs.append(b)
        off += len(b)
    h = json.dumps(header, separators=(",", ":")).encode("utf-8")
    h += b" " * (-len(h) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(h)))
        f.write(h)
        for b in blobs:
            f.write(b)


def save_weights(model: I2UVHandNet, path: str, template: Optional[str] = None) -> None:
    cfg = model.cfg if template is None else model.cfg.replace(template=template)
    write_safetensors(path, export_state_dict(model), cfg.to_metadata())


def read_weights(path: str) -> Tuple[I2UVConfig, Dict[str, torch.Tensor]]:
    from safetensors import safe_open

    tensors: Dict[str, torch.Tensor] = {}
    with safe_open(path, framework="pt") as f:
        md = f.metadata()
        for k in f.keys():
            tensors[k] = f.get_tensor(k)
    return I2UVConfig.from_metadata(md), tensors


def load_weights(path: str, dtype: torch.dtype = torch.float32) -> I2UVHandNet:
    """Builds the model described by the file's metadata and loads its tensors (strict, with
    errors naming the key and the expected/found shapes; num_batches_tracked and fc.* ignored)."""
    cfg, tensors = read_weights(path)
    model = I2UVHandNet(cfg)
    load_tensors(model, tensors)
    return model.to(dtype).eval()


def load_tensors(model: I2UVHandNet, tensors: Dict[str, torch.Tensor]) -> None:
    ignore = lambda k: k.endswith("num_batches_tracked") or k.startswith("encoder.fc.")  # noqa: E731
    expected = {k: v for k, v in model.state_dict().items() if not ignore(k)}
    given = {k: v for k, v in tensors.items() if not ignore(k)}
    errors = []
    for k, v in expected.items():
        if k not in given:
            errors.append(f"missing tensor {k!r} (expected shape {list(v.shape)})")
        elif tuple(given[k].shape) != tuple(v.shape):
            errors.append(f"tensor {k!r}: expected shape {list(v.shape)}, found {list(given[k].shape)}")
    for k in given:
        if k not in expected:
            errors.append(f"unexpected tensor {k!r} (shape {list(given[k].shape)})")
    if errors:
        raise ValueError("weights do not match the configuration:\n  " + "\n  ".join(errors))
    with torch.no_grad():
        sd = model.state_dict()
        for k, v in given.items():
            sd[k].copy_(v.to(sd[k].dtype))


# ----------------------------------------------------------------------------------------------
# Multiply-add counting (used by bench_torch.py)
# ----------------------------------------------------------------------------------------------

def count_conv_macs(model: I2UVHandNet, batch: int = 1, size: Optional[int] = None) -> Dict[str, int]:
    """MACs per image of every Conv2d (Cout*Cin/groups*kh*kw*Ho*Wo), by part:
    backbone (encoder.*), laterals, decoder, srnet. Non-conv ops are not counted."""
    size = size or model.cfg.input_size
    parts = {"backbone": 0, "laterals": 0, "decoder": 0, "srnet": 0}
    part_of = {"encoder": "backbone", "lateral": "laterals", "decoder": "decoder", "srnet": "srnet"}
    hooks = []

    def mk(name: str):
        part = part_of[name.split(".")[0]]

        def hook(m: nn.Conv2d, inp, out):
            kh, kw = m.kernel_size
            macs = m.out_channels * (m.in_channels // m.groups) * kh * kw * out.shape[2] * out.shape[3]
            parts[part] += int(macs)
        return hook

    for name, m in model.named_modules():
        if isinstance(m, nn.Conv2d):
            hooks.append(m.register_forward_hook(mk(name)))
    try:
        p = next(model.parameters())
        with torch.inference_mode():
            model(torch.zeros(1, 3, size, size, dtype=p.dtype, device=p.device))
    finally:
        for h in hooks:
            h.remove()
    parts["total"] = sum(parts.values())
    return parts


if __name__ == "__main__":
    for name, cfg in CONFIGS.items():
        m = I2UVHandNet(cfg)
        n = sum(v.numel() for v in export_state_dict(m).values())
        print(f"{name:7s} {cfg.backbone:9s} S={cfg.input_size:4d} tensors={len(export_state_dict(m))} "
              f"values={n}")
