"""mock-clip and mock-dino: their embeddings equal the formulas in their docstrings, recomputed with numpy."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from eval_helpers import fixed_images, np_mock_clip_image, np_mock_dino_image

from gaussedit.errors import ConfigError, PluginError
from gaussedit.evaluation import MockClipConfig, MockClipEncoder, MockDinoConfig, MockDinoEncoder
from gaussedit.guidance.mock_vocab import DEFAULT_RGB
from gaussedit.protocols import Encoder
from gaussedit.registry import Registry


def test_mock_clip_images_match_the_formula():
    images = fixed_images(0, n=4)
    enc = MockClipEncoder()
    got = enc.embed_images(torch.from_numpy(images).float())
    assert got.dtype == torch.float32 and got.shape == (4, 6)
    expected = np.stack([np_mock_clip_image(x.astype(np.float32).astype(np.float64)) for x in images])
    np.testing.assert_allclose(got.numpy(), expected, atol=1e-6, rtol=0)


def test_mock_clip_threshold_and_empty_object():
    x = np.full((1, 6, 6, 3), 0.3)
    x[0, 2:4, 2:4] = (0.32, 0.3, 0.3)  # within a 0.05 threshold of the border colour: no object pixel, o = m
    got = MockClipEncoder().embed_images(torch.from_numpy(x)).numpy()[0]
    np.testing.assert_allclose(got, np_mock_clip_image(x[0]), atol=1e-7)
    np.testing.assert_allclose(got[3:], got[:3], atol=1e-7)
    tight = MockClipEncoder(MockClipConfig(object_threshold=0.01)).embed_images(torch.from_numpy(x)).numpy()[0]
    np.testing.assert_allclose(tight[3:], (0.32, 0.3, 0.3), atol=1e-7)  # now the 2x2 square is the object


def test_mock_clip_texts_are_the_vocabulary_colour():
    enc = MockClipEncoder()
    got = enc.embed_texts(["a red cube", "A Blue sphere on a stone", "a cube", ""]).numpy()
    np.testing.assert_array_equal(got[0], [1, 0, 0, 1, 0, 0])
    np.testing.assert_array_equal(got[1], [0, 0, 1, 0, 0, 1])
    np.testing.assert_allclose(got[2], [*DEFAULT_RGB, *DEFAULT_RGB])  # no colour word: the vocabulary default
    np.testing.assert_array_equal(got[3], np.zeros(6))
    # a uniform red image embeds exactly like "a red ..." text
    red = torch.zeros(1, 5, 5, 3)
    red[..., 0] = 1.0
    assert torch.equal(enc.embed_images(red)[0], enc.embed_texts(["a red sphere"])[0])


@pytest.mark.parametrize("grid", [1, 2, 3])
def test_mock_dino_matches_the_formula(grid):
    images = fixed_images(1, n=3, size=(9, 7))
    enc = MockDinoEncoder(MockDinoConfig(grid=grid))
    got = enc.embed_images(torch.from_numpy(images))
    assert got.dtype == torch.float32 and got.shape == (3, 3 * grid * grid)
    expected = np.stack([np_mock_dino_image(x, grid) for x in images])
    np.testing.assert_allclose(got.numpy(), expected, atol=1e-6, rtol=0)


def test_mock_dino_is_image_only():
    enc = MockDinoEncoder()
    assert enc.has_text is False
    with pytest.raises(ConfigError, match="image-only"):
        enc.embed_texts(["a red cube"])
    with pytest.raises(ConfigError, match="smaller than its 2x2 grid"):
        enc.embed_images(torch.ones(1, 1, 5, 3))


def test_registered_as_encoders():
    reg = Registry()
    assert {"mock-clip", "mock-dino"} <= set(reg.names("encoder"))
    clip = reg.create("encoder", "mock-clip", {"object_threshold": 0.1})
    dino = reg.create("encoder", "mock-dino", {"grid": 3})
    assert isinstance(clip, Encoder) and isinstance(dino, Encoder)
    assert clip.has_text and not dino.has_text
    assert clip.fingerprint != MockClipEncoder().fingerprint  # parameters are part of the fingerprint
    assert dino.fingerprint == MockDinoEncoder(MockDinoConfig(grid=3)).fingerprint
    with pytest.raises(ConfigError):
        reg.create("encoder", "mock-dino", {"grid": 0})
    with pytest.raises(ConfigError):
        reg.create("encoder", "mock-clip", {"colour": 1})
    with pytest.raises(PluginError, match="gaussedit.encoders"):
        reg.create("encoder", "mock-clipp")
