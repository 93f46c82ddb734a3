"""Memory at real size (issue 20): UNet calls in chunks from a measured per-row cost, the twin's backward with
activation checkpointing, onnxruntime's session options, and exports that hold only the files their graphs
reference. Chunking and checkpointing change no values: the tests compare bytes."""

from __future__ import annotations

import gzip
import importlib.util
import json
from pathlib import Path

import pytest
import torch

from gaussedit.errors import ConfigError
from gaussedit.memory import available_memory, current_rss, measure_peak, peak_rss
from gaussedit.models.tokenizer import bytes_to_unicode, load_clip_tokenizer
from gaussedit_onnx.batching import RowBudget, run_in_batches, run_in_chunks
from gaussedit_onnx.export import export_module, referenced_files
from gaussedit_onnx.models import OnnxModelConfig, TwinEncoder, load_onnx_model
from gaussedit_onnx.session import OnnxSession

ROOT = Path(__file__).resolve().parents[2]


# ------------------------------------------------------------------------------------------ process memory
def test_peak_window_sees_an_allocation_and_the_overall_peak_survives_the_reset() -> None:
    import mmap

    before = peak_rss()
    with measure_peak() as window:
        # 64 MiB of fresh pages, each touched (an anonymous mapping: malloc could hand back memory already
        # resident, which no resident-set counter sees grow; a clean-clone CI run read 0 growth for np.ones)
        block = mmap.mmap(-1, 64 * 2**20)
        for offset in range(0, len(block), mmap.PAGESIZE):
            block[offset] = 1
    block.close()
    assert window.growth >= 48 * 2**20
    assert window.overall >= max(before, window.peak)
    assert current_rss() > 0 and available_memory() > 0


# ------------------------------------------------------------------------------------------ chunks
def test_run_in_batches_pads_only_static_batches() -> None:
    seen: list[tuple[int, int]] = []

    def run(rows: slice, pad: int) -> torch.Tensor:
        seen.append((rows.stop - rows.start, pad))
        return torch.arange(rows.start, rows.stop + pad)

    assert run_in_batches(5, 2, run).tolist() == [0, 1, 2, 3, 4]
    assert seen == [(2, 0), (2, 0), (1, 1)]
    seen.clear()
    assert run_in_batches(5, 2, run, static=False).tolist() == [0, 1, 2, 3, 4]
    assert seen == [(2, 0), (2, 0), (1, 0)]
    assert run_in_chunks(5, 3, lambda s: torch.arange(s.start, s.stop)).tolist() == [0, 1, 2, 3, 4]


def test_row_budget_measures_one_row_then_fills_the_budget(monkeypatch) -> None:
    """The decision logic, with the measured growth injected (the kernel's RSS counters lag under load, so the
    real measurement is tested on its own above)."""
    from contextlib import contextmanager

    import gaussedit_onnx.batching as batching
    from gaussedit.memory import PeakWindow

    @contextmanager
    def fake_window():
        window = PeakWindow(start=100 * 2**20)
        yield window
        window.peak = window.start + 40 * 2**20  # one row: 40 MiB

    monkeypatch.setattr(batching, "measure_peak", fake_window)
    calls: list[int] = []

    def run(rows: slice) -> torch.Tensor:
        calls.append(rows.stop - rows.start)
        return torch.arange(rows.start, rows.stop, dtype=torch.float32) + 1

    budget = RowBudget("test", budget_bytes=100 * 2**20)
    out = budget.run(7, "key", run)
    assert out.tolist() == [float(i + 1) for i in range(7)]  # every row once, in order
    assert budget.row_cost["key"] == 40 * 2**20
    assert calls == [1, 2, 2, 2]  # one row measured, then 100 // 40 = 2 rows per call
    calls.clear()
    assert budget.run(7, "key", run).tolist() == [float(i + 1) for i in range(7)]
    assert calls == [2, 2, 2, 1]  # measured: no single-row call any more
    fixed = RowBudget("test", fixed=3)
    calls.clear()
    fixed.run(7, "other", run)
    assert calls == [3, 3, 1]
    capped = RowBudget("test", budget_bytes=10 * 2**30, call_cap_bytes=80 * 2**20)
    capped.row_cost["key"] = 40 * 2**20
    calls.clear()
    capped.run(7, "key", run)
    assert calls == [2, 2, 2, 1]  # the per-call cap wins over a large budget
    floored = RowBudget("test", budget_bytes=100 * 2**20, estimate=lambda key: 60 * 2**20)
    calls.clear()
    floored.run(3, "key", run)
    assert floored.row_cost["key"] == 60 * 2**20  # the shapes' estimate floors a low measurement
    assert calls == [1, 1, 1]
    broken = RowBudget("test", budget_bytes=100 * 2**20, estimate=lambda key: 1 / 0)
    broken.run(3, "key", run)
    assert broken.row_cost["key"] == 40 * 2**20  # a failing estimate leaves the measurement alone


def test_unet_row_estimate_follows_the_graph_shapes(tiny_export) -> None:
    from gaussedit_onnx.plan import unet_row_estimate

    pipe = tiny_export()
    estimate = unet_row_estimate(pipe.folder / "unet" / "model.onnx")
    one = estimate((4, 8, 8))
    assert one > 0
    assert estimate((4, 16, 16)) > 3 * one  # activations scale with the latent's area
    assert estimate(((4, 8, 8), 2)) > one  # a two-frame group holds two rows
    model = load_onnx_model(OnnxModelConfig(path=str(pipe.folder), intra_op_threads=1))
    assert model.denoiser.budget.estimate is not None


def test_unet_chunks_give_the_same_bytes_as_one_call(tiny_export) -> None:
    pipe = tiny_export()
    whole = load_onnx_model(OnnxModelConfig(path=str(pipe.folder), unet_batch=64, intra_op_threads=1))
    rows = load_onnx_model(OnnxModelConfig(path=str(pipe.folder), unet_batch=1, intra_op_threads=1))
    auto = load_onnx_model(OnnxModelConfig(path=str(pipe.folder), memory_budget_gib=0.001, intra_op_threads=1))
    g = torch.Generator().manual_seed(1)
    noisy = torch.randn(6, 4, 8, 8, generator=g)
    t = torch.tensor([10, 500, 500, 900, 20, 999])
    cond = whole.text_encoder.encode(["a"] * 6)
    reference = whole.denoiser.predict_noise(noisy, t, cond)
    assert torch.equal(rows.denoiser.predict_noise(noisy, t, cond), reference)
    assert torch.equal(auto.denoiser.predict_noise(noisy, t, cond), reference)
    assert auto.denoiser.budget.row_cost  # measured on the first call


def test_unet_batch_and_budget_are_checked() -> None:
    with pytest.raises(ConfigError, match="unet_batch"):
        OnnxModelConfig(path="x", unet_batch=0)
    with pytest.raises(ConfigError, match="memory_budget_gib"):
        OnnxModelConfig(path="x", memory_budget_gib=-1.0)


# ------------------------------------------------------------------------------------------ the twin's backward
@pytest.mark.parametrize("backward", ["checkpoint", "auto"])
def test_checkpointed_twin_gives_the_stored_routes_values_and_gradients(tiny_export, backward: str) -> None:
    pipe = tiny_export()
    stored = load_onnx_model(OnnxModelConfig(path=str(pipe.folder), vae_backward="store"))
    other = load_onnx_model(
        OnnxModelConfig(path=str(pipe.folder), vae_backward=backward, memory_budget_gib=1e-6)
    )
    assert isinstance(other.codec.encoder, TwinEncoder)
    g = torch.Generator().manual_seed(2)
    images = torch.rand(3, 3, 32, 32, generator=g) * 2 - 1
    weights = torch.randn(3, 4, 4, 4, generator=g)
    results = []
    for model in (stored, other):
        x = images.clone().requires_grad_(True)
        latents = model.codec.encode(x)
        (latents * weights).sum().backward()
        results.append((latents.detach(), x.grad))
    assert torch.equal(results[0][0], results[1][0])
    assert torch.equal(results[0][1], results[1][1])


def test_checkpointed_twin_recomputes_in_the_backward(tiny_export, monkeypatch) -> None:
    pipe = tiny_export()
    model = load_onnx_model(OnnxModelConfig(path=str(pipe.folder), vae_backward="checkpoint"))
    encoder = model.codec.encoder
    calls = []
    original = encoder._chunk
    monkeypatch.setattr(encoder, "_chunk", lambda x: calls.append(x.shape[0]) or original(x))
    x = (torch.rand(3, 3, 32, 32) * 2 - 1).requires_grad_(True)
    latents = model.codec.encode(x)
    assert calls == [1, 1, 1]  # one image at a time
    latents.sum().backward()
    assert calls == [1, 1, 1, 1, 1, 1]  # each image's forward again, in the backward


# ------------------------------------------------------------------------------------------ sessions
def test_session_options_reach_onnxruntime(tiny_export) -> None:
    pipe = tiny_export()
    path = pipe.folder / "vae_decoder" / "model.onnx"
    session = OnnxSession(path, label="d", cpu_mem_arena=False, graph_optimization="basic")
    options = session.session.get_session_options()
    assert options.enable_cpu_mem_arena is False
    assert "BASIC" in str(options.graph_optimization_level)
    with pytest.raises(ConfigError, match="graph_optimization"):
        OnnxSession(path, label="d", graph_optimization="most")


# ------------------------------------------------------------------------------------------ exports
def test_export_folder_holds_only_referenced_files(tmp_path: Path) -> None:
    module = torch.nn.Sequential(torch.nn.Linear(64, 64), torch.nn.ReLU(), torch.nn.Linear(64, 8))
    path = export_module(
        module, [torch.randn(1, 64)], tmp_path / "m" / "model.onnx", input_names=["x"], output_names=["y"],
        external_data="weights.pb",
    )  # fmt: skip
    assert set(path.parent.iterdir()) == referenced_files(path) == {path, path.parent / "weights.pb"}
    inline = export_module(module, [torch.randn(1, 64)], tmp_path / "n" / "model.onnx", input_names=["x"],
                           output_names=["y"])  # fmt: skip
    assert set(inline.parent.iterdir()) == referenced_files(inline) == {inline}
    # re-exporting over a folder leaves no stale file behind
    export_module(module, [torch.randn(1, 64)], path, input_names=["x"], output_names=["y"], external_data="weights.pb")
    assert set(path.parent.iterdir()) == {path, path.parent / "weights.pb"}
    assert oct((path.parent / "weights.pb").stat().st_mode & 0o777) == oct(path.stat().st_mode & 0o777)


def _export_script():
    spec = importlib.util.spec_from_file_location("export_sd15", ROOT / "examples" / "export" / "export_sd15.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_clip_tokenizer_files_are_built_from_the_bpe_merges_as_clip_builds_them(tmp_path: Path) -> None:
    script = _export_script()
    merges = ["p h", "o t", "ph ot", "phot o</w>", "a</w> x"]
    bpe = tmp_path / "bpe.txt.gz"
    with gzip.open(bpe, "wt", encoding="utf-8") as f:
        f.write('"bpe_simple_vocab_16e6.txt#version: 0.2\n' + "\n".join(merges) + "\n")
    script.write_clip_tokenizer(bpe, tmp_path / "tokenizer")
    vocab = json.loads((tmp_path / "tokenizer" / "vocab.json").read_text())
    alphabet = list(bytes_to_unicode().values())
    assert len(alphabet) == 256 and len(set(alphabet)) == 256
    assert vocab["!"] == 0 and vocab[alphabet[0] + "</w>"] == 256
    assert vocab["ph"] == 512 and vocab["photo</w>"] == 515
    assert vocab["<|startoftext|>"] == len(vocab) - 2 and vocab["<|endoftext|>"] == len(vocab) - 1
    tokenizer = load_clip_tokenizer(tmp_path / "tokenizer")
    ids = tokenizer(["photo"])[0].tolist()
    assert ids[:3] == [vocab["<|startoftext|>"], vocab["photo</w>"], vocab["<|endoftext|>"]]


# ------------------------------------------------------------------------------------------ one resolution truth
def test_the_render_size_sets_the_models_resolution_and_a_mismatch_warns(tiny_export, caplog) -> None:
    import logging

    from gaussedit.edit import EditEngine, load_edit_config
    from gaussedit.scene.procedural import cube_on_ground

    pipe = tiny_export()
    scene = cube_on_ground(face_resolution=4, ground_spacing=0.5)
    base = ["view_sampler.width=32", "view_sampler.height=32", "edit.resolution=[32, 32]", "init.num_points=50",
            "guidance.model='sd-onnx'", f"guidance.model_params={{path={str(pipe.folder)!r}}}"]  # fmt: skip
    config = load_edit_config("mock", base, roi=scene.roi_spec, prompt="a horse", iterations=1)
    engine = EditEngine(scene.gaussians, config)
    assert engine.ctx.guidance.model.resolution == (32, 32)  # the export says 64: the renders' size wins
    assert engine.ctx.setup_warnings == []
    explicit = load_edit_config(
        "mock", base + ["guidance.model_params.resolution=[64, 64]"], roi=scene.roi_spec, prompt="a horse", iterations=1
    )
    engine = EditEngine(scene.gaussians, explicit)
    assert engine.ctx.guidance.model.resolution == (64, 64)
    assert len(engine.ctx.setup_warnings) == 1 and "4.0x the pixels" in engine.ctx.setup_warnings[0]
    assert not [r for r in caplog.records if "are resized to" in r.getMessage()]  # not before the run starts
    with caplog.at_level(logging.WARNING):
        engine.ctx.config.edit.iterations = 0
        engine.run()
    assert [r.getMessage() for r in caplog.records if "are resized to" in r.getMessage()] == engine.ctx.setup_warnings


def test_auto_stores_the_last_images_the_budget_holds_and_checkpoints_the_others(tiny_export, monkeypatch) -> None:
    pipe = tiny_export()
    model = load_onnx_model(OnnxModelConfig(path=str(pipe.folder), vae_backward="auto", memory_budget_gib=1.0))
    encoder = model.codec.encoder
    encoder.budget.budget_bytes = 150
    encoder.budget.row_cost[(3, 32, 32)] = 100  # as if measured: the budget holds one image
    calls = []
    original = encoder._chunk
    monkeypatch.setattr(encoder, "_chunk", lambda x: calls.append(float(x.detach().sum())) or original(x))
    x = (torch.rand(3, 3, 32, 32, generator=torch.Generator().manual_seed(5)) * 2 - 1).requires_grad_(True)
    latents = model.codec.encode(x)
    assert len(calls) == 3
    latents.sum().backward()
    recomputed = calls[3:]
    assert recomputed == [float(x[1].detach().sum()), float(x[0].detach().sum())]  # the first two again, the stored last one not
