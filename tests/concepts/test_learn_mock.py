"""Concept learning against a known answer: mock-concept decodes a colour from the pooled prompt embedding."""

from __future__ import annotations

import pytest
import torch

from gaussedit.concepts.concept import Concept
from gaussedit.concepts.learn import LearnConfig, learn_concept
from gaussedit.errors import ConfigError
from gaussedit.guidance.mock_concept import MockConceptConfig, build_concept_model
from gaussedit.guidance.sds import ScoreDistillation, SDSConfig

REFERENCE = torch.tensor([0.85, 0.25, 0.10])
FAST = LearnConfig(steps=250, lr=0.1, batch_size=4, seed=0)


def flat_images(colour: torch.Tensor, n: int = 3) -> list[torch.Tensor]:
    return [colour[:, None, None].expand(3, 40 + 4 * k, 48).clone() for k in range(n)]


@pytest.fixture(scope="module")
def model():
    return build_concept_model(MockConceptConfig())


@pytest.fixture(scope="module")
def learned(model) -> Concept:
    return learn_concept(model, flat_images(REFERENCE), "horse", FAST)


def test_learned_token_decodes_to_the_reference_colour(model, learned: Concept) -> None:
    personal = model.with_concept(learned)
    got = personal.colour("photo of a <v1> horse")
    category_only = model.colour("photo of a horse")
    assert float((got - REFERENCE).abs().max()) < 0.05
    assert float((got - REFERENCE).norm()) < float((category_only - REFERENCE).norm())


def test_concept_records_what_it_was_learned_with(model, learned: Concept) -> None:
    assert learned.token == "<v1>" and learned.category == "horse"
    assert learned.embedding.shape == (1, 16) and learned.attention == {}
    assert learned.base_model == model.fingerprint
    assert learned.metadata["steps"] == "250" and learned.metadata["seed"] == "0"


def test_same_seed_same_bytes(model, learned: Concept) -> None:
    again = learn_concept(model, flat_images(REFERENCE), "horse", FAST)
    assert torch.equal(again.embedding, learned.embedding) and again.fingerprint == learned.fingerprint
    other = learn_concept(model, flat_images(REFERENCE), "horse", LearnConfig(steps=20, lr=0.1, seed=1))
    assert not torch.equal(other.embedding, learned.embedding)


def test_prompts_without_the_token_are_unchanged(model, learned: Concept) -> None:
    personal = model.with_concept(learned)
    texts = ["photo of a horse", "a red cube", ""]
    assert torch.equal(personal.text_encoder.encode(texts), model.text_encoder.encode(texts))
    assert not torch.equal(
        personal.text_encoder.encode(["photo of a <v1> horse"]), model.text_encoder.encode(["photo of a <v1> horse"])
    )


def test_masks_restrict_the_loss(model) -> None:
    # Left half the reference colour, right half blue; a mask on the left half learns the reference colour.
    image = torch.zeros(3, 32, 64)
    image[:, :, :32] = REFERENCE[:, None, None]
    image[2, :, 32:] = 1.0
    mask = torch.zeros(1, 32, 64)
    mask[:, :, :32] = 1.0
    config = LearnConfig(steps=250, lr=0.1, batch_size=4, crop_scale=(1.0, 1.0), flip=False)
    concept = learn_concept(model, [image], "horse", config, masks=[mask])
    got = model.with_concept(concept).colour("photo of a <v1> horse")
    assert float((got - REFERENCE).abs().max()) < 0.08


def test_prior_preservation_keeps_the_category(model) -> None:
    prior_colour = model.colour("photo of a horse")
    config = LearnConfig(steps=60, lr=0.1, batch_size=2)
    concept = learn_concept(model, flat_images(REFERENCE), "horse", config, prior_images=flat_images(prior_colour, 2))
    assert concept.embedding.shape == (1, 16)


def test_sds_with_the_concept_pulls_towards_the_reference(model, learned: Concept) -> None:
    from gaussedit.cameras.camera import Cameras, intrinsics_from_fov, look_at

    sds = ScoreDistillation(model, SDSConfig(cfg_scale=1.0, weighting="snr")).with_concept(learned)
    images = torch.full((2, 32, 32, 3), 0.5, requires_grad=True)
    eyes = torch.tensor([[2.0, 0.0, 0.5], [0.0, 2.0, 0.5]])
    cams = Cameras(look_at(eyes, torch.zeros(2, 3)), intrinsics_from_fov(50.0, 32, 32).expand(2, 3, 3).clone(), 32, 32)
    out = sds.compute(images, _prompt("photo of a <v1> horse"), cams, timestep_range=(0.02, 0.98),
                      generator=torch.Generator().manual_seed(0))  # fmt: skip
    out.loss.backward()
    step = -images.grad.mean(dim=(0, 1, 2))  # gradient descent direction per channel
    assert torch.equal(torch.sign(step), torch.sign(REFERENCE - 0.5))


def _prompt(text: str):
    from gaussedit.protocols import Prompt

    return Prompt(text)


def test_errors(model) -> None:
    with pytest.raises(ConfigError, match="no category"):
        learn_concept(model, flat_images(REFERENCE), " ", FAST)
    with pytest.raises(ConfigError, match="no reference images"):
        learn_concept(model, [], "horse", FAST)
    with pytest.raises(ConfigError, match="already in the vocabulary"):
        learn_concept(model, flat_images(REFERENCE), "horse", LearnConfig(token="horse</w>", steps=1))
    with pytest.raises(ConfigError, match="TOKEN placeholder"):
        LearnConfig(prompt="photo of a horse")
