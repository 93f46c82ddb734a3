"""CLIP directional similarity and DINO similarity: equal to a numpy hand computation of the documented formulas
with the mock encoders (1e-6), and undefined cases reported as None with flags, never NaN."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from eval_helpers import fixed_images, np_mock_clip_image, np_mock_dino_image, np_normalize

from gaussedit.evaluation import (
    MockClipEncoder,
    MockDinoEncoder,
    clip_directional_similarity,
    dino_similarity,
    directional_similarity,
    embedding_similarity,
    l2_normalize,
)


def test_directional_matches_hand_computation():
    orig = fixed_images(2, n=4, square_rgb=(0.1, 0.2, 0.9))
    edit = fixed_images(3, n=4, square_rgb=(0.9, 0.1, 0.1))
    enc = MockClipEncoder()
    text = enc.embed_texts(["a blue cube", "a red cube"])
    got = clip_directional_similarity(torch.from_numpy(orig), torch.from_numpy(edit), text[0], text[1], enc)

    e_o = np.stack([np_mock_clip_image(x) for x in orig])
    e_e = np.stack([np_mock_clip_image(x) for x in edit])
    t_o, t_e = np.array([0, 0, 1, 0, 0, 1.0]), np.array([1, 0, 0, 1, 0, 0.0])
    d_i = np_normalize(e_e) - np_normalize(e_o)
    d_t = np_normalize(t_e) - np_normalize(t_o)
    expected = (d_i @ d_t) / (np.linalg.norm(d_i, axis=1) * np.linalg.norm(d_t))
    np.testing.assert_allclose(got.per_view, expected, atol=1e-6, rtol=0)
    assert got.mean == pytest.approx(expected.mean(), abs=1e-6)
    assert got.mean > 0.5  # blue -> red images along blue -> red text
    d = got.as_dict()
    assert d["mean_x100"] == pytest.approx(100 * got.mean) and d["defined_views"] == 4
    assert not d["zero_image_delta"] and not d["zero_text_delta"]
    # the opposite prompt direction flips the sign
    back = clip_directional_similarity(torch.from_numpy(orig), torch.from_numpy(edit), text[1], text[0], enc)
    np.testing.assert_allclose(back.per_view, -expected, atol=1e-6)


def test_zero_image_delta_is_reported_not_nan():
    images = torch.from_numpy(fixed_images(4, n=3))
    enc = MockClipEncoder()
    text = enc.embed_texts(["a blue cube", "a red cube"])
    got = clip_directional_similarity(images, images.clone(), text[0], text[1], enc)
    assert got.per_view == [None, None, None] and got.mean is None
    assert got.zero_image_delta and got.zero_image_delta_views == [0, 1, 2] and not got.zero_text_delta
    text_json = json.dumps(got.as_dict(), allow_nan=False)
    assert "NaN" not in text_json and json.loads(text_json)["mean_x100"] is None


def test_partly_zero_delta_averages_the_defined_views():
    emb_o = torch.tensor([[1.0, 0, 0], [1.0, 0, 0]])
    emb_e = torch.tensor([[1.0, 0, 0], [0.0, 1, 0]])  # view 0 unchanged, view 1 turned towards +y
    got = directional_similarity(emb_o, emb_e, torch.tensor([1.0, 0, 0]), torch.tensor([0.0, 1, 0]))
    assert got.per_view[0] is None and got.per_view[1] == pytest.approx(1.0, abs=1e-12)
    assert got.mean == pytest.approx(1.0, abs=1e-12) and got.zero_image_delta_views == [0]


def test_zero_text_delta():
    emb = torch.rand(2, 6, generator=torch.Generator().manual_seed(0))
    enc = MockClipEncoder()
    text = enc.embed_texts(["a blue cube", "a blue sphere"])  # mock-clip sees colour only
    got = directional_similarity(emb, emb.flip(0), text[0], text[1])
    assert got.zero_text_delta and got.per_view == [None, None] and got.mean is None


@pytest.mark.parametrize("broadcast", [False, True])
def test_dino_matches_hand_computation(broadcast):
    edit = fixed_images(5, n=3)
    ref = fixed_images(6, n=1 if broadcast else 3, size=(12, 10))  # another size: the encoder sees means only
    enc = MockDinoEncoder()
    got = dino_similarity(torch.from_numpy(edit), torch.from_numpy(ref), enc)
    e = np.stack([np_mock_dino_image(x) for x in edit])
    r = np.stack([np_mock_dino_image(x) for x in ref])
    r = np.broadcast_to(r, e.shape)
    expected = ((np_normalize(e) * np_normalize(r)).sum(axis=1) + 1) / 2
    np.testing.assert_allclose(got.per_view, expected, atol=1e-6, rtol=0)
    assert got.mean == pytest.approx(expected.mean(), abs=1e-6)
    assert got.reference == ("broadcast" if broadcast else "per-view")


def test_dino_of_identical_images_is_exactly_one():
    images = torch.from_numpy(fixed_images(7, n=5)).float()
    got = dino_similarity(images, images.clone(), MockDinoEncoder())
    assert got.per_view == [1.0] * 5 and got.mean == 1.0


def test_zero_embeddings_are_undefined():
    got = embedding_similarity(torch.tensor([[0.0, 0, 0], [1.0, 2, 3]]), torch.tensor([1.0, 2, 3]))
    assert got.per_view == [None, 1.0] and got.mean == 1.0 and got.zero_embedding_views == [0]
    assert torch.equal(l2_normalize(torch.zeros(2, 3)), torch.zeros(2, 3, dtype=torch.float64))


def test_opposite_embeddings_give_zero():
    got = embedding_similarity(torch.tensor([[1.0, -1.0]]), torch.tensor([[-1.0, 1.0]]))
    assert got.per_view[0] == pytest.approx(0.0, abs=1e-12) and not math.isnan(got.mean)


def test_shape_errors():
    with pytest.raises(ValueError):
        directional_similarity(torch.zeros(2, 3), torch.zeros(3, 3), torch.zeros(3), torch.zeros(3))
    with pytest.raises(ValueError):
        directional_similarity(torch.zeros(2, 3), torch.zeros(2, 3), torch.zeros(4), torch.zeros(4))
    with pytest.raises(ValueError):
        embedding_similarity(torch.zeros(3, 3), torch.zeros(2, 3))
