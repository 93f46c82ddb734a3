"""``sam-onnx`` (issue 25): Segment Anything from its ONNX exports, on tiny exports in SAM's and samexporter's
layouts (gaussedit_onnx.tiny_sam: a small exact colour segmenter behind SAM's interface)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from PIL import Image

from gaussedit.errors import ConfigError
from gaussedit.segment.protocol import SegmentPrompt
from gaussedit.testing import check_segmenter
from gaussedit.testing.segment_check import two_shapes_view
from gaussedit_onnx.segment_anything import (
    PIXEL_MEAN,
    PIXEL_STD,
    SPEC,
    SamOnnxConfig,
    SamOnnxSegmenter,
    sam_prompt,
)
from gaussedit_onnx.tiny_sam import export_tiny_sam

LAYOUTS = {
    "samexporter, normalised input, one mask": {"preprocess": False, "multimask": False, "names": "samexporter"},
    "samexporter --use-preprocess, four masks": {"preprocess": True, "multimask": True, "names": "samexporter"},
    "encoder.onnx + decoder.onnx": {"preprocess": False, "multimask": True, "names": "plain"},
}


@pytest.fixture(scope="module")
def exports(tmp_path_factory):
    return {label: export_tiny_sam(tmp_path_factory.mktemp("sam"), **options) for label, options in LAYOUTS.items()}


def click(x: float, y: float, *more: tuple[float, float, bool]) -> SegmentPrompt:
    points = [(x, y)] + [(px, py) for px, py, _ in more]
    return SegmentPrompt(torch.tensor(points), torch.tensor([True] + [lab for _, _, lab in more]))


@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_every_layout_passes_the_segmenter_kit_with_the_semantic_checks(exports, layout):
    report = check_segmenter(SPEC, {"path": str(exports[layout].folder)}, name="sam-onnx", semantic=True)
    assert {"segment-semantic", "call-deterministic", "segment-any-size"} <= set(report.checks)  # raises on a failure


def reference_mask(export, image: torch.Tensor, prompt: SegmentPrompt) -> torch.Tensor:
    """SamPredictor's steps written out on the torch modules the export came from: resize the longest side to S
    (PIL bilinear), normalise, pad; points to SAM's frame (minus half a pixel, scaled), a padding point; the
    low-resolution logits up to S, cropped, up to the view; logits > 0."""
    s = export.encoder.image_size
    height, width = image.shape[:2]
    scale = s / max(height, width)
    h, w = int(height * scale + 0.5), int(width * scale + 0.5)
    rgb = (image * 255).round().to(torch.uint8).numpy()
    resized = torch.from_numpy(np.asarray(Image.fromarray(rgb).resize((w, h), Image.Resampling.BILINEAR), np.float32))
    x = (resized.permute(2, 0, 1) - torch.tensor(PIXEL_MEAN)[:, None, None]) / torch.tensor(PIXEL_STD)[:, None, None]
    padded = F.pad(x, (0, s - w, 0, s - h))[None]
    with torch.no_grad():
        embedding = export.encoder(resized if export.encoder.preprocess else padded)
        coords = torch.cat([prompt.points - 0.5, torch.zeros(1, 2)]) * torch.tensor([w / width, h / height])
        labels = torch.cat([prompt.labels.float(), torch.tensor([-1.0])])
        e = embedding.shape[-1]
        _, ious, low = export.decoder(embedding, coords[None], labels[None], torch.zeros(1, 1, 4 * e, 4 * e),
                                      torch.zeros(1), torch.tensor([float(height), float(width)]))  # fmt: skip
    logits = low[:, int(ious.argmax())][None]
    logits = F.interpolate(logits, size=(s, s), mode="bilinear", align_corners=False)[..., :h, :w]
    logits = F.interpolate(logits, size=(height, width), mode="bilinear", align_corners=False)[0, 0]
    return (logits > 0).float()


@pytest.mark.parametrize("layout", list(LAYOUTS))
@pytest.mark.parametrize("size", [(48, 64), (64, 40)])  # landscape and portrait: the crop follows the aspect
def test_the_masks_are_sam_predictors_steps_on_the_torch_modules(exports, layout, size):
    image, _, _, disc, square = two_shapes_view(*size)
    h, w = size
    segmenter = SamOnnxSegmenter(SamOnnxConfig(path=str(exports[layout].folder)))
    for prompt in (click(w * 0.3, h * 0.5), click(w * 0.75, h * 0.5), click(w * 0.3, h * 0.5, (w * 0.75, h * 0.5,
                                                                                                 False))):  # fmt: skip
        mask = segmenter.segment(image, prompt)
        expected = reference_mask(exports[layout], image, prompt)
        assert mask.shape == (h, w) and mask.dtype == torch.float32
        assert float((mask != expected).float().mean()) <= 0.002, float((mask != expected).float().mean())
        assert float(mask.sum()) > 0.5 * min(float(disc.sum()), float(square.sum()))


def test_the_preprocessing_outside_the_graph_is_the_one_inside_it(exports):
    """samexporter's two encoder layouts (normalised and padded here, or in the graph) give the same masks."""
    image, _, _, disc, _ = two_shapes_view()
    outside = SamOnnxSegmenter(SamOnnxConfig(path=str(exports["samexporter, normalised input, one mask"].folder)))
    inside = SamOnnxSegmenter(SamOnnxConfig(path=str(exports["samexporter --use-preprocess, four masks"].folder)))
    prompt = click(19.0, 24.0)
    torch.testing.assert_close(outside.embed(image), inside.embed(image), atol=1e-5, rtol=1e-5)
    assert torch.equal(outside.segment(image, prompt), inside.segment(image, prompt))


def test_a_click_is_given_to_sam_half_a_pixel_back_and_a_point_prompt_is_padded():
    coords, labels = sam_prompt(SegmentPrompt(torch.tensor([[10.5, 4.5], [2.0, 3.0]]), torch.tensor([True, False])))
    assert coords.tolist() == [[10.0, 4.0], [1.5, 2.5], [0.0, 0.0]]
    assert labels.tolist() == [1.0, 0.0, -1.0]
    coords, labels = sam_prompt(SegmentPrompt(torch.zeros(0, 2), torch.zeros(0, dtype=torch.bool),
                                              torch.tensor([1.5, 2.5, 20.5, 30.5])))  # fmt: skip
    assert coords.tolist() == [[1.0, 2.0], [20.0, 30.0]] and labels.tolist() == [2.0, 3.0]  # no padding with a box


def test_more_clicks_on_the_same_view_encode_it_once(exports, monkeypatch):
    segmenter = SamOnnxSegmenter(SamOnnxConfig(path=str(exports["encoder.onnx + decoder.onnx"].folder)))
    calls = []
    run = segmenter.encoder.run
    monkeypatch.setattr(segmenter.encoder, "run", lambda *a, **k: calls.append(1) or run(*a, **k))
    image = two_shapes_view()[0]
    first = segmenter.segment(image, click(19.0, 24.0))
    segmenter.segment(image, click(48.0, 24.0))
    assert torch.equal(segmenter.segment(image, click(19.0, 24.0)), first) and len(calls) == 1
    other = image.clone()
    other[0, 0] = 0.0
    segmenter.segment(other, click(19.0, 24.0))
    assert len(calls) == 2  # another view is encoded


def test_multimask_picks_the_best_predicted_iou_or_the_mask_named(exports):
    image, _, _, disc, _ = two_shapes_view()
    folder = str(exports["encoder.onnx + decoder.onnx"].folder)
    best = SamOnnxSegmenter(SamOnnxConfig(path=folder)).segment(image, click(19.0, 24.0))
    tight = SamOnnxSegmenter(SamOnnxConfig(path=folder, multimask="0")).segment(image, click(19.0, 24.0))
    single = SamOnnxSegmenter(SamOnnxConfig(path=str(exports["samexporter, normalised input, one mask"].folder)))
    assert torch.equal(best, single.segment(image, click(19.0, 24.0)))  # mask 1 (tau) has the best IoU
    assert float(tight.sum()) < float(best.sum()) and bool((tight <= best).all())  # mask 0: tau / 4
    with pytest.raises(ConfigError, match="returns 4 mask"):
        SamOnnxSegmenter(SamOnnxConfig(path=folder, multimask="7")).segment(image, click(19.0, 24.0))


def test_bad_folders_and_graphs_are_one_line(exports, tmp_path):
    with pytest.raises(ConfigError, match="path is not set"):
        SamOnnxSegmenter(SamOnnxConfig())
    with pytest.raises(ConfigError, match="is not a folder"):
        SamOnnxSegmenter(SamOnnxConfig(path=str(tmp_path / "missing")))
    with pytest.raises(ConfigError, match="has no encoder graph"):
        SamOnnxSegmenter(SamOnnxConfig(path=str(tmp_path)))
    export = exports["samexporter, normalised input, one mask"]
    both = tmp_path / "both"
    both.mkdir()
    for file in (export.encoder_file, export.decoder_file):
        shutil.copy(file, both / file.name)
    shutil.copy(export.encoder_file, both / "encoder.onnx")
    with pytest.raises(ConfigError, match=r"has 2 \(encoder.onnx, tiny_sam.encoder.onnx\) encoder graph"):
        SamOnnxSegmenter(SamOnnxConfig(path=str(both)))
    assert SamOnnxSegmenter(SamOnnxConfig(path=str(both), encoder="encoder.onnx")).name == "sam-onnx:tiny_sam"
    with pytest.raises(ConfigError, match="has no input 'image_embeddings'"):
        SamOnnxSegmenter(SamOnnxConfig(path=str(both), encoder="encoder.onnx", decoder="encoder.onnx"))
    with pytest.raises(ConfigError, match="SAM's image encoder takes one image"):
        SamOnnxSegmenter(SamOnnxConfig(path=str(both), encoder="tiny_sam.decoder.onnx"))
    with pytest.raises(ConfigError, match="the decoder .* does not exist"):
        SamOnnxSegmenter(SamOnnxConfig(path=str(both), encoder="encoder.onnx", decoder="nope.onnx"))
    with pytest.raises(ConfigError, match="multimask"):
        SamOnnxConfig(path=str(both), multimask="all")
    segmenter = SamOnnxSegmenter(SamOnnxConfig(path=str(export.folder)))
    with pytest.raises(ConfigError, match="outside the view"):
        segmenter.segment(two_shapes_view()[0], click(64.0, 10.0))
    with pytest.raises(ConfigError, match=r"takes an \(H, W, 3\) view"):
        segmenter.segment(torch.ones(8, 8), click(1.0, 1.0))


def test_gaussedit_select_with_sam_onnx_selects_the_clicked_cube(exports, cube_scene_file, tmp_path, capsys):
    """The command line end to end with ``--segmenter sam-onnx``: a click on the cube of a rendered view, segmented
    on every view by the tiny export (the cube's colour against the grey ground), lifted to the cube's Gaussians."""
    from gaussedit.cli.main import main
    from gaussedit.scene.roi import parse_roi
    from gaussedit.scene.selection import Selection

    scene, path = cube_scene_file
    orbit = ["--views", "4", "--size", "128"]
    assert main(["render", str(path), "--out", str(tmp_path / "views"), *orbit]) == 0
    image = torch.from_numpy(np.array(Image.open(tmp_path / "views" / "view_000.png").convert("RGB"))).float() / 255
    ys, xs = torch.nonzero(image.max(-1).values - image.min(-1).values > 0.3, as_tuple=True)  # the coloured cube
    x, y = int(xs.float().median()), int(ys.float().median())
    out = tmp_path / "sel.safetensors"
    folder = exports["samexporter, normalised input, one mask"].folder
    capsys.readouterr()
    assert main(["select", str(path), "--click", f"{x},{y}", *orbit, "--segmenter", "sam-onnx", "--segmenter-param",
                 f"path={folder}", "--out", str(out)]) == 0  # fmt: skip
    selection = Selection.load(out)
    cube = parse_roi(scene.roi_spec).contains(scene.gaussians.means)
    iou = float((selection.mask & cube).sum()) / float((selection.mask | cube).sum())
    assert iou >= 0.9, iou
    assert "(sam-onnx:tiny_sam)" in selection.description
