"""Model configurations: frozen dataclasses and the named presets (dsec, small, edge, tiny)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

from evaedge.errors import EvaedgeError

LEVELS = (32, 16, 8)  # the paper's SMR levels, coarse to fine (feature strides)
STRIDES = (2, 4, 8, 16, 32)  # encoder stage strides


@dataclass(frozen=True)
class ModelConfig:
    """Everything that fixes the network's shapes, plus the bin timing it is trained for.

    enc_channels: encoder widths at strides 2, 4, 8, 16, 32 (the last three are the pyramid).
    enc_blocks: residual blocks (two 3×3 convs each) after the strided conv at each stride.
    levels: SMR level strides, coarse to fine, halving each time (paper: 32, 16, 8); a finer last
    level (4) helps when flows are only a few pixels. hidden, head: ConvGRU and FlowHead widths,
    one per level. upsample: "convex" (RAFT-style learned 3×3 convex combination from the finest
    level to full resolution) or "bilinear".
    warp: "gather" (fast in onnxruntime) or "grid_sample" (same numbers).
    corr_radius: 0 is the paper's GRU input; r > 0 adds (2r+1)² local-correlation channels
    (ref · warped features), an explicit motion cue that makes short CPU training converge.
    separable: the SMR levels' ConvGRU and FlowHead 3×3 convs become depthwise 3×3 + pointwise 1×1.
    resample: how bilinear upsampling (between levels, and upsample="bilinear") is computed:
    "resize" (F.interpolate: an ONNX Resize) or "shuffle" (same numbers as a fixed 3×3 conv +
    DepthToSpace; measured no faster than Resize here, and fixed-size exports only: its batch
    reshape leaves a symbolic dim that a dynamic H/W export rejects).
    """

    name: str = "custom"
    enc_channels: tuple[int, int, int, int, int] = (16, 24, 32, 48, 64)
    enc_blocks: tuple[int, int, int, int, int] = (0, 0, 1, 0, 0)
    levels: tuple[int, ...] = LEVELS
    hidden: tuple[int, ...] = (64, 48, 32)
    head: tuple[int, ...] = (64, 48, 32)
    upsample: str = "convex"
    mask_channels: int = 64
    corr_radius: int = 0  # > 0: add a local correlation of warped and reference features (r)
    fine_corr: int = 0  # 4: a 3×3 correlation of bin 0's and this bin's stride-4 features, folded
    # into the finest level's GRU input by space-to-depth (state ref4): sub-cell motion at 1/8
    fine_channels: int = 8  # ... of those features projected (1×1 conv) to this many channels
    warp: str = "gather"
    separable: bool = False
    resample: str = "resize"
    bins: int = 11
    tau_us: int = 5000
    normalization: str = "bin"
    height: int = 240  # nominal resolution (MACs are reported here)
    width: int = 320

    def __post_init__(self):
        if self.upsample not in ("convex", "bilinear"):
            raise EvaedgeError(f"config: upsample must be convex or bilinear, not {self.upsample!r}")
        if self.resample not in ("resize", "shuffle"):
            raise EvaedgeError(f"config: resample must be resize or shuffle, not {self.resample!r}")
        if self.warp not in ("gather", "grid_sample"):
            raise EvaedgeError(f"config: warp must be gather or grid_sample, not {self.warp!r}")
        ok = (len(self.levels) >= 2 and all(s in STRIDES for s in self.levels)
              and all(a == 2 * b for a, b in zip(self.levels, self.levels[1:])))
        if not ok:
            raise EvaedgeError(f"config: levels must halve from a stride in {STRIDES}, got {self.levels}")
        if self.fine_corr and (self.fine_corr not in STRIDES or 2 * self.fine_corr != self.levels[-1]):
            raise EvaedgeError(f"config: fine_corr must be half the finest level's stride "
                               f"({self.levels[-1] // 2}) or 0, not {self.fine_corr}")
        if len(self.hidden) != len(self.levels) or len(self.head) != len(self.levels):
            raise EvaedgeError("config: hidden and head need one width per level")
        if self.bins < 2:
            raise EvaedgeError(f"config: bins must be >= 2, not {self.bins}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict, source: str = "config") -> "ModelConfig":
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise EvaedgeError(f"{source}: unknown model config keys {unknown}")
        values = {k: tuple(v) if isinstance(v, (list, tuple)) else v for k, v in data.items()}
        return cls(**values)

    def replace(self, **changes) -> "ModelConfig":
        return ModelConfig.from_dict({**self.to_dict(), **changes})


PRESETS: dict[str, ModelConfig] = {
    # The paper's scale: ≈5.0 M parameters, ≈16.8 GMAC per bin step at 480×640, 21 bins / 5 ms.
    "dsec": ModelConfig(name="dsec", enc_channels=(32, 64, 96, 128, 128), enc_blocks=(1, 2, 1, 1, 0),
                        hidden=(96, 96, 128), head=(96, 96, 96), mask_channels=128,
                        bins=21, tau_us=5000, height=480, width=640),
    # Trainable on two CPU cores in well under an hour.
    # Its finest SMR level is 1/4 (synth flows of a few pixels are sub-pixel at 1/8), and a 3×3
    # local correlation joins the GRU input (an explicit motion cue for a short CPU training).
    "small": ModelConfig(name="small", enc_channels=(16, 24, 32, 40, 48), enc_blocks=(0, 0, 1, 0, 0),
                         levels=(32, 16, 8, 4), hidden=(48, 40, 40, 24), head=(32, 32, 32, 24),
                         mask_channels=32, corr_radius=1,
                         bins=11, tau_us=5000, height=240, width=320),
    # For a two-core CPU at τ = 5 ms (benchmarks/edge_design.py, docs/edge.md): three levels (no 1/4),
    # ConvGRU/FlowHead 3×3 convs depthwise-separable with GRU inputs padded to a multiple of 16
    # (onnxruntime's blocked depthwise kernel), bilinear ×8 from 1/8.
    # Its encoder is `small`'s (same widths): trained with --init-encoder from the default model,
    # the SMR levels learn on features that already carry motion (from scratch, at these widths
    # or narrower, the loss stayed flat for 1,000+ steps); the 3×3 local correlation stays too,
    # and a fine one at stride 4 (fine_corr) gives the 1/8 level the sub-cell motion of small flows
    # (a few px per window: without it the model's flow was anti-correlated with the truth).
    "edge": ModelConfig(name="edge", enc_channels=(16, 24, 32, 40, 48), enc_blocks=(0, 0, 1, 0, 0),
                        levels=(32, 16, 8), hidden=(32, 32, 32), head=(32, 32, 32), upsample="bilinear",
                        mask_channels=32, corr_radius=1, fine_corr=4, separable=True,
                        bins=11, tau_us=5000, height=240, width=320),
    # For tests: tiny and fast at 64×96.
    "tiny": ModelConfig(name="tiny", enc_channels=(4, 8, 8, 8, 8), enc_blocks=(0, 0, 0, 0, 0),
                        hidden=(8, 8, 8), head=(8, 8, 8), mask_channels=8,
                        bins=5, tau_us=5000, height=64, width=96),
}


def get_preset(name: str) -> ModelConfig:
    """The named preset; EvaedgeError listing the known names otherwise."""
    try:
        return PRESETS[name]
    except KeyError:
        raise EvaedgeError(f"unknown preset {name!r}; known: {', '.join(PRESETS)}") from None
