"""int8 dynamic quantization of an export's UNet (onnxruntime's ``quantize_dynamic``), cached or shipped.

SDS evaluates the UNet without gradient on every step, and on a CPU its fp32 matrix products are most of a step's
time at full size. onnxruntime's dynamic quantization stores the chosen ops' weights as int8 and quantizes each
activation per call (``MatMulInteger``/``ConvInteger`` with a scale and zero point), with no calibration data:

* :func:`quantize_unet` writes a quantized copy of ``unet/model.onnx`` (weights in one external file) and
  measures its agreement with the fp32 graph on a seeded probe: the cosine similarity and the relative error of
  ε̂ over a batch of noisy latents at timesteps spread over the schedule, with random conditioning
  (:class:`Agreement`); the figures go into ``quantization.json`` beside the graph.
* :func:`quantize_export` makes a whole export folder whose UNet is quantized (the other parts copied), a
  folder ``sd-onnx`` loads like any other: ``python -m gaussedit_onnx.quantize EXPORT OUT``.
* The model parameter ``unet_quantization = "int8"`` does the same at load time into the cache
  (``$GAUSSEDIT_CACHE_DIR/quantized/<key>``, keyed by the export's fingerprint and the options), once.

The cross-attention K/V projections (``attn2.to_k``/``to_v``) stay in fp32 by default: concept tokens
(:mod:`gaussedit_onnx.concepts`) replace exactly those weights by initializer overrides, which a quantized
weight would not take.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from gaussedit.errors import ConfigError

logger = logging.getLogger(__name__)

QUANTIZED_DATA = "weights_int8.pb"
"""External-data file of a quantized graph."""

REPORT = "quantization.json"
"""Written beside the quantized graph."""

KEEP_FP32_DEFAULT = ("attn2/to_k", "attn2/to_v")
"""Node-name fragments left in fp32 (concept tokens override these weights)."""


@dataclass
class QuantizeOptions:
    """How the UNet is quantized.

    Attributes:
        op_types: the ONNX op types whose weights become int8 (``MatMul``: the attention and feed-forward
            projections; ``Conv``: the resnet convolutions, which onnxruntime's ``ConvInteger`` runs slower than
            fp32 on many CPUs, so they are left out by default).
        per_channel: one scale per output channel instead of per tensor (more accurate, a little slower).
        keep_fp32: node-name fragments whose nodes stay in fp32.
        probe_latent: (h, w) of the agreement probe's latents (None: the UNet's static size, else 32 x 32).
        probe_rows: noisy latents in the probe.
    """

    op_types: tuple[str, ...] = ("MatMul",)
    per_channel: bool = False
    keep_fp32: tuple[str, ...] = KEEP_FP32_DEFAULT
    probe_latent: tuple[int, int] | None = None
    probe_rows: int = 4

    def key(self) -> str:
        """A short string that tells option sets apart (for the cache)."""
        ops = "+".join(sorted(self.op_types))
        return f"{ops}-{'pc' if self.per_channel else 'pt'}-{len(self.keep_fp32)}"


@dataclass
class Agreement:
    """ε̂ of the quantized UNet against the fp32 one on the probe.

    Attributes:
        cosine: cosine similarity of the flattened ε̂ (1 = same direction).
        relative_error: ||ε̂_q − ε̂|| / ||ε̂||.
        seconds_fp32, seconds_int8: wall time of the probe call on each.
        latent: (h, w) of the probe; rows: its batch.
    """

    cosine: float
    relative_error: float
    seconds_fp32: float
    seconds_int8: float
    latent: tuple[int, int]
    rows: int

    @property
    def speedup(self) -> float:
        return self.seconds_fp32 / max(self.seconds_int8, 1e-9)


@dataclass
class QuantizeReport:
    """What ``quantization.json`` records."""

    source: str
    options: dict[str, Any]
    quantized_nodes: int
    fp32_bytes: int
    int8_bytes: int
    seconds: float
    agreement: dict[str, Any] | None = None
    onnxruntime: str = field(default_factory=lambda: __import__("onnxruntime").__version__)


def _nodes_to_exclude(model_path: Path, fragments: Sequence[str]) -> list[str]:
    import onnx

    model = onnx.load(str(model_path), load_external_data=False)
    return [n.name for n in model.graph.node if any(f in n.name for f in fragments)]


def _folder_bytes(model_path: Path) -> int:
    from gaussedit_onnx.fingerprint import external_files

    return sum(p.stat().st_size for p in [model_path, *external_files(model_path)])


def quantize_unet(source: Path, target: Path, options: QuantizeOptions | None = None) -> QuantizeReport:
    """Quantize the graph ``source`` (a UNet ``model.onnx``) into ``target`` (a ``model.onnx`` path; its folder
    gets ``weights_int8.pb`` and ``quantization.json``), then measure the agreement (see the module docstring)."""
    from onnxruntime.quantization import QuantType, quantize_dynamic

    options = options or QuantizeOptions()
    source, target = Path(source), Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix=".quantize-", dir=target.parent) as scratch:
        staged = Path(scratch) / "model.onnx"
        quantize_dynamic(
            str(source),
            str(staged),
            op_types_to_quantize=list(options.op_types),
            per_channel=options.per_channel,
            weight_type=QuantType.QInt8,
            nodes_to_exclude=_nodes_to_exclude(source, options.keep_fp32),
            use_external_data_format=True,
            extra_options={"MatMulConstBOnly": True},
        )
        import onnx

        model = onnx.load(str(staged))
        quantized = sum(1 for n in model.graph.node if n.op_type in ("MatMulInteger", "ConvInteger", "DynamicQuantizeLinear"))
        for stale in (target, target.parent / QUANTIZED_DATA):
            stale.unlink(missing_ok=True)
        onnx.save_model(model, str(target), save_as_external_data=True, all_tensors_to_one_file=True,
                        location=QUANTIZED_DATA, size_threshold=1024)  # fmt: skip
        del model
    (target.parent / QUANTIZED_DATA).chmod(target.stat().st_mode & 0o777)
    report = QuantizeReport(
        source=str(source),
        options={**asdict(options), "op_types": list(options.op_types), "keep_fp32": list(options.keep_fp32)},
        quantized_nodes=quantized,
        fp32_bytes=_folder_bytes(source),
        int8_bytes=_folder_bytes(target),
        seconds=round(time.perf_counter() - start, 1),
    )
    agreement = measure_agreement(source, target, options)
    report.agreement = {**asdict(agreement), "speedup": round(agreement.speedup, 3)}
    (target.parent / REPORT).write_text(json.dumps(asdict(report), indent=2) + "\n")
    logger.info(
        "quantized %s: %d int8 nodes, %.2f -> %.2f GiB; eps-hat cosine %.4f, relative error %.3g, %.2fx faster",
        source, quantized, report.fp32_bytes / 2**30, report.int8_bytes / 2**30, agreement.cosine,
        agreement.relative_error, agreement.speedup,
    )  # fmt: skip
    return report


def _probe_feeds(session: Any, options: QuantizeOptions) -> tuple[dict[str, np.ndarray], tuple[int, int]]:
    inputs = {i.name: i for i in session.get_inputs()}
    shape = inputs["sample"].shape
    h = shape[2] if isinstance(shape[2], int) else None
    w = shape[3] if isinstance(shape[3], int) else None
    latent = options.probe_latent or (h or 32, w or 32)
    batch = shape[0] if isinstance(shape[0], int) else options.probe_rows
    rng = np.random.default_rng(0)
    hidden = inputs["encoder_hidden_states"].shape
    length = hidden[1] if isinstance(hidden[1], int) else 77
    feeds: dict[str, np.ndarray] = {
        "sample": rng.standard_normal((batch, shape[1] or 4, *latent)).astype(np.float32),
        "encoder_hidden_states": rng.standard_normal((batch, length, hidden[2])).astype(np.float32),
    }
    steps = np.linspace(50, 950, batch)
    t = inputs["timestep"]
    feeds["timestep"] = steps.astype(np.int64 if "int64" in t.type else np.float32)
    if len(t.shape) == 0:
        feeds["timestep"] = feeds["timestep"][0].reshape(())
    if "camera" in inputs:
        feeds["camera"] = rng.standard_normal((batch, 16)).astype(np.float32)
    if "num_frames" in inputs:
        feeds["num_frames"] = np.array(batch, dtype=np.int64).reshape(inputs["num_frames"].shape or ())
    for name, spec in inputs.items():  # the graph's own float types
        if name in feeds and "float16" in spec.type:
            feeds[name] = feeds[name].astype(np.float16)
    return feeds, latent


def measure_agreement(fp32: Path, int8: Path, options: QuantizeOptions | None = None) -> Agreement:
    """ε̂ of ``int8`` against ``fp32`` on the seeded probe (see :class:`Agreement`)."""
    import onnxruntime as ort

    options = options or QuantizeOptions()
    so = ort.SessionOptions()
    so.log_severity_level = 3
    outputs, seconds = [], []
    feeds: dict[str, np.ndarray] = {}
    latent = (0, 0)
    for path in (fp32, int8):
        session = ort.InferenceSession(str(path), sess_options=so, providers=["CPUExecutionProvider"])
        if not feeds:
            feeds, latent = _probe_feeds(session, options)
        session.run(None, feeds)  # warm-up
        start = time.perf_counter()
        outputs.append(session.run(None, feeds)[0].astype(np.float64).ravel())
        seconds.append(time.perf_counter() - start)
        del session
    a, b = outputs
    cosine = float(a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-30))
    relative = float(np.linalg.norm(b - a) / max(np.linalg.norm(a), 1e-30))
    return Agreement(cosine, relative, seconds[0], seconds[1], (int(latent[0]), int(latent[1])), int(feeds["sample"].shape[0]))


def quantize_export(source: str | Path, target: str | Path, options: QuantizeOptions | None = None) -> QuantizeReport:
    """A copy of the export folder ``source`` at ``target`` with its UNet quantized (see the module docstring).

    Files other than the UNet's are hard-linked where the file system allows, else copied.

    Raises:
        ConfigError: ``source`` is not an export folder, or ``target`` exists and is not empty.
    """
    from gaussedit_onnx.layout import find_export

    export = find_export(source)
    target = Path(target)
    if target.exists() and (not target.is_dir() or any(target.iterdir())):
        raise ConfigError(f"{target} exists and is not an empty folder; name a new folder for the quantized export")
    target.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{target.name}-", dir=target.parent))
    try:
        unet = export.models["unet"]
        unet_folder = unet.parent.relative_to(export.root)
        for path in sorted(export.root.rglob("*")):
            rel = path.relative_to(export.root)
            if path.is_dir() or (rel.parent == unet_folder and path.suffix != ".json"):
                continue
            dest = staging / rel
            dest.parent.mkdir(parents=True, exist_ok=True)
            try:
                os.link(path, dest)
            except OSError:
                shutil.copy2(path, dest)
        report = quantize_unet(unet, staging / unet_folder / "model.onnx", options)
        if target.exists():
            target.rmdir()
        staging.rename(target)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return report


def cached_quantized_unet(unet: Path, fingerprint: str, options: QuantizeOptions | None = None,
                          root: Path | None = None) -> Path:
    """The quantized copy of ``unet`` in the cache, made on first use (atomically: a half-written copy is never
    used). ``fingerprint`` identifies the export (:func:`~gaussedit_onnx.concepts.export_fingerprint`)."""
    from gaussedit.concepts.cache import cache_dir

    options = options or QuantizeOptions()
    folder = (root or cache_dir()) / "quantized" / f"{fingerprint}-{options.key()}"
    model = folder / "model.onnx"
    if model.is_file() and (folder / REPORT).is_file():
        return model
    folder.parent.mkdir(parents=True, exist_ok=True)
    logger.info("quantizing %s to int8 once (cached in %s); this takes a minute or more at full size", unet, folder)
    staging = Path(tempfile.mkdtemp(prefix=f".{folder.name}-", dir=folder.parent))
    try:
        quantize_unet(unet, staging / "model.onnx", options)
        shutil.rmtree(folder, ignore_errors=True)
        staging.rename(folder)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return model


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m gaussedit_onnx.quantize EXPORT OUT``: a shippable export with an int8 UNet."""
    parser = argparse.ArgumentParser(prog="python -m gaussedit_onnx.quantize", description=main.__doc__)
    parser.add_argument("export", type=Path, help="an sd-onnx / mvdream-onnx export folder")
    parser.add_argument("out", type=Path, help="the new folder")
    parser.add_argument("--ops", default="MatMul", help="op types to quantize, comma-separated (MatMul,Conv)")
    parser.add_argument("--per-channel", action="store_true", help="one scale per output channel")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    options = QuantizeOptions(op_types=tuple(o.strip() for o in args.ops.split(",") if o.strip()),
                              per_channel=args.per_channel)  # fmt: skip
    try:
        report = quantize_export(args.export, args.out, options)
    except ConfigError as exc:
        print(f"quantize: {exc}", file=sys.stderr)
        return 2
    agreement = report.agreement or {}
    print(f"wrote {args.out}: eps-hat cosine {agreement.get('cosine', float('nan')):.4f}, relative error "
          f"{agreement.get('relative_error', float('nan')):.3g}, {agreement.get('speedup', float('nan')):.2f}x "
          f"the fp32 UNet on the probe")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
