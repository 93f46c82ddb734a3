"""Concept files: gaussedit's safetensors format (exact round trip, stable bytes), Custom Diffusion's delta.bin and
diffusers' weights + token files (written here with TinyUNet's attn2 shapes), refused pickles, one-line errors."""

from __future__ import annotations

import logging
import pathlib
from pathlib import Path

import pytest
import torch
from safetensors.torch import save_file

from gaussedit.concepts import Concept
from gaussedit.concepts.files import FORMAT, load_concept, save_concept
from gaussedit.errors import ConfigError
from gaussedit.registry import Registry

ATTN2 = "mid_block.attentions.0.transformer_blocks.0.attn2"  # TinyUNet's cross-attention: to_k/to_v Linear(32, 32)
D = 32


def rand(*shape: int, seed: int = 0) -> torch.Tensor:
    return torch.randn(*shape, generator=torch.Generator().manual_seed(seed))


def a_concept(**overrides) -> Concept:
    values = dict(
        token="<v1>",
        embedding=rand(1, D),
        category="horse",
        attention={f"{ATTN2}.to_k": rand(D, D, seed=1), f"{ATTN2}.to_v": rand(D, D, seed=2)},
        base_model="0123456789abcdef",
        metadata={chr(ord("a") + k): f"value {k}" for k in range(12)} | {"format": "not ours", "steps": "250"},
    )
    values.update(overrides)
    return Concept(**values)


def assert_one_line(exc: pytest.ExceptionInfo, *needles: str) -> None:
    message = str(exc.value)
    assert "\n" not in message, message
    for needle in needles:
        assert needle in message, message


# ---------------------------------------------------------------------------------------------------- our format
def test_round_trip_is_exact_and_bytes_are_stable(tmp_path: Path) -> None:
    concept = a_concept()
    a = save_concept(concept, tmp_path / "a.safetensors")
    b = save_concept(a_concept(), tmp_path / "sub" / "b.safetensors")
    assert a.read_bytes() == b.read_bytes()  # same concept, same bytes (safetensors orders metadata at random)
    loaded = load_concept(a)
    assert (loaded.token, loaded.category, loaded.base_model) == ("<v1>", "horse", "0123456789abcdef")
    assert torch.equal(loaded.embedding, concept.embedding)
    assert list(loaded.attention) == list(concept.attention)
    assert all(torch.equal(loaded.attention[k], concept.attention[k]) for k in concept.attention)
    assert loaded.metadata == concept.metadata  # "format" in metadata does not collide with the file's format key
    assert loaded.fingerprint == concept.fingerprint == a_concept().fingerprint
    assert len(concept.fingerprint) == 16
    assert load_concept(tmp_path).fingerprint == concept.fingerprint  # the folder's only concept file


def test_metadata_keys_and_overrides(tmp_path: Path) -> None:
    from safetensors import safe_open

    path = save_concept(a_concept(attention={}), tmp_path / "c.safetensors")
    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata()
        assert set(f.keys()) == {"embedding"}
    assert meta["format"] == FORMAT and meta["token"] == "<v1>" and meta["meta.format"] == "not ours"
    assert meta["fingerprint"] == a_concept(attention={}).fingerprint
    renamed = load_concept(path, token="<dog>", category="dog")
    assert (renamed.token, renamed.category) == ("<dog>", "dog") and renamed.attention == {}


def test_damaged_file_is_refused(tmp_path: Path) -> None:
    path = save_concept(a_concept(), tmp_path / "c.safetensors")
    data = bytearray(path.read_bytes())
    data[-1] ^= 0x40  # flip a bit of the last tensor's last value
    path.write_bytes(bytes(data))
    with pytest.raises(ConfigError) as exc:
        load_concept(path)
    assert_one_line(exc, str(path), "fingerprint")
    path.write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{not json")
    with pytest.raises(ConfigError) as exc:
        load_concept(path)
    assert_one_line(exc, str(path), "not a readable safetensors file")


# ------------------------------------------------------------------------------------ Custom Diffusion's delta.bin
def write_delta(folder: Path, *, tokens: dict | None = None, extra_unet: dict | None = None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    unet = {f"{ATTN2}.to_k.weight": rand(D, D, seed=1), f"{ATTN2}.to_v.weight": rand(D, D, seed=2)}
    unet.update(extra_unet or {})
    delta = {"unet": unet, "modifier_token": {"<new1>": rand(D, seed=3)} if tokens is None else tokens}
    torch.save(delta, folder / "delta.bin")
    return folder / "delta.bin"


def test_custom_diffusion_delta_bin(tmp_path: Path, caplog) -> None:
    extra = {f"{ATTN2}.to_q.weight": rand(D, D), f"{ATTN2}.to_out.0.weight": rand(D, D)}
    extra[f"{ATTN2}.to_out.0.bias"] = rand(D)
    path = write_delta(tmp_path / "cd", extra_unet=extra)  # --freeze_model crossattn also saves to_q/to_out
    with caplog.at_level(logging.WARNING, logger="gaussedit.concepts.files"):
        concept = load_concept(path, token="<v1>", category="horse")
    assert (concept.token, concept.category, concept.base_model) == ("<v1>", "horse", "")
    assert sorted(concept.attention) == [f"{ATTN2}.to_k", f"{ATTN2}.to_v"]
    assert all(w.shape == (D, D) and w.dtype == torch.float32 for w in concept.attention.values())
    assert torch.equal(concept.attention[f"{ATTN2}.to_v"], rand(D, D, seed=2))
    assert concept.embedding.shape == (1, D) and torch.equal(concept.embedding[0], rand(D, seed=3))
    assert concept.metadata["source_token"] == "<new1>"
    assert concept.metadata["source_format"] == "custom-diffusion-delta"
    assert "3 Custom Diffusion weight(s) other than attn2 to_k/to_v are not applied" in caplog.text
    assert load_concept(tmp_path / "cd").token == "<new1>"  # the folder works too; the published name by default


def test_delta_with_two_tokens_needs_token(tmp_path: Path) -> None:
    path = write_delta(tmp_path, tokens={"<new1>": rand(1, D, seed=4), "<new2>": rand(1, D, seed=5)})
    with pytest.raises(ConfigError) as exc:
        load_concept(path)
    assert_one_line(exc, str(path), "several tokens (<new1>, <new2>)", "token=")
    assert torch.equal(load_concept(path, token="<new2>").embedding, rand(1, D, seed=5))


# ------------------------------------------------------------------------------------------------ diffusers' format
def write_diffusers(folder: Path, *, binary: bool = False, tokens: tuple[str, ...] = ("<new1>",)) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    weights = {
        f"{ATTN2}.processor.to_k_custom_diffusion.weight": rand(D, D, seed=1),
        f"{ATTN2}.processor.to_v_custom_diffusion.weight": rand(D, D, seed=2),
        f"{ATTN2}.processor.to_q_custom_diffusion.weight": rand(D, D, seed=6),
        f"{ATTN2}.processor.to_out_custom_diffusion.0.weight": rand(D, D, seed=7),
        f"{ATTN2}.processor.to_out_custom_diffusion.0.bias": rand(D, seed=8),
    }
    path = folder / ("pytorch_custom_diffusion_weights" + (".bin" if binary else ".safetensors"))
    torch.save(weights, path) if binary else save_file(weights, path)
    for k, token in enumerate(tokens):
        embedding = {token: rand(D, seed=10 + k)}
        if binary:
            torch.save(embedding, folder / f"{token}.bin")
        else:
            save_file(embedding, folder / f"{token}.safetensors", metadata={"format": "pt"})
    return path


@pytest.mark.parametrize("binary", [False, True])
def test_diffusers_custom_diffusion(tmp_path: Path, binary: bool, caplog) -> None:
    weights = write_diffusers(tmp_path / "out", binary=binary)
    for path in (weights, tmp_path / "out"):
        with caplog.at_level(logging.WARNING, logger="gaussedit.concepts.files"):
            concept = load_concept(path, category="horse")
        assert concept.token == "<new1>" and concept.category == "horse"
        assert sorted(concept.attention) == [f"{ATTN2}.to_k", f"{ATTN2}.to_v"]
        assert torch.equal(concept.attention[f"{ATTN2}.to_k"], rand(D, D, seed=1))
        assert torch.equal(concept.embedding, rand(1, D, seed=10))
    assert "not applied" in caplog.text and "to_q_custom_diffusion" in caplog.text
    assert load_concept(weights, token="<v1>").token == "<v1>"  # renamed


def test_diffusers_several_token_files(tmp_path: Path) -> None:
    weights = write_diffusers(tmp_path, tokens=("<new1>", "<new2>"))
    with pytest.raises(ConfigError) as exc:
        load_concept(weights)
    assert_one_line(exc, str(tmp_path), "several token embedding files (<new1>, <new2>)", "token=")
    assert torch.equal(load_concept(weights, token="<new2>").embedding, rand(1, D, seed=11))
    with pytest.raises(ConfigError, match="'<new3>' is not one of them"):
        load_concept(weights, token="<new3>")


def test_diffusers_without_token_file(tmp_path: Path) -> None:
    weights = write_diffusers(tmp_path, tokens=())
    with pytest.raises(ConfigError) as exc:
        load_concept(tmp_path)
    assert_one_line(exc, str(weights), "missing token embedding")


# ------------------------------------------------------------------------------------------- pickles are refused
class Marker:
    """Unpickled unsafely, this would create the marker file."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (pathlib.Path.touch, (self.marker,))


@pytest.mark.parametrize("where", ["delta", "token-file"])
def test_pickled_objects_are_refused_and_never_run(tmp_path: Path, where: str) -> None:
    marker = tmp_path / "ran"
    if where == "delta":
        path = tmp_path / "delta.bin"
        torch.save({"unet": {}, "modifier_token": {"<new1>": Marker(marker)}}, path)
    else:
        write_diffusers(tmp_path, binary=True, tokens=())
        path = tmp_path / "<new1>.bin"
        torch.save({"<new1>": Marker(marker)}, path)
    with pytest.raises(ConfigError) as exc:
        load_concept(tmp_path)
    assert_one_line(exc, str(path), "holds pickled objects other than tensors and is refused")
    assert not marker.exists()


# ----------------------------------------------------------------------------------------------------- other errors
@pytest.mark.parametrize(
    "case, needle",
    [
        ("missing", "not found"),
        ("empty-folder", "unknown concept format"),
        ("unknown-safetensors", "unknown concept format (keys 'weight')"),
        ("unknown-bin", "unknown concept format (keys 'state_dict')"),
        ("garbage-bin", "not a torch file of tensors that loads safely"),
        ("no-token", "missing token embedding"),
        ("not-a-tensor", "malformed tensors"),
        ("bad-shape", "malformed tensors"),
        ("width", "takes 32 inputs but the token embedding has 16 channels"),
        ("structure", "unexpected structure"),
        ("unet-key", "is not a cross-attention (attn2) weight"),
        ("compressed", "compressed (low-rank) delta"),
        ("newer", "'gaussedit-concept/2' is not supported"),
    ],
)
def test_errors_are_one_line_and_name_the_file(tmp_path: Path, case: str, needle: str) -> None:
    path = tmp_path / "delta.bin"
    if case == "missing":
        path = tmp_path / "nowhere.safetensors"
    elif case == "empty-folder":
        path = tmp_path
    elif case == "unknown-safetensors":
        path = tmp_path / "w.safetensors"
        save_file({"weight": rand(2, 2)}, path)
    elif case == "unknown-bin":
        path = tmp_path / "model.ckpt"
        torch.save({"state_dict": {"embed": rand(1, D)}}, path)
    elif case == "garbage-bin":
        path.write_bytes(b"xx: not a pickle")
    elif case == "no-token":
        write_delta(tmp_path, tokens={})
    elif case == "not-a-tensor":
        write_delta(tmp_path, tokens={"<new1>": "a string"})
    elif case == "bad-shape":
        write_delta(tmp_path, tokens={"<new1>": rand(1, 2, D)})
    elif case == "width":
        write_delta(tmp_path, tokens={"<new1>": rand(16)})
    elif case == "structure":
        torch.save({"unet": [rand(D, D)], "modifier_token": {}}, path)
    elif case == "unet-key":
        write_delta(tmp_path, extra_unet={"conv_in.weight": rand(D, 4, 3, 3)})
    elif case == "compressed":
        write_delta(tmp_path, extra_unet={f"{ATTN2}.to_k.weight": {"u": rand(D, 2), "v": rand(2, D)}})
    elif case == "newer":
        path = tmp_path / "c.safetensors"
        save_file({"embedding": rand(1, D)}, path, metadata={"format": "gaussedit-concept/2", "token": "<v1>"})
    with pytest.raises(ConfigError) as exc:
        load_concept(path)
    assert_one_line(exc, str(path), needle)


# ---------------------------------------------------------------------------------------------------------- registry
def test_registry_builds_a_concept_from_a_file(tmp_path: Path) -> None:
    path = save_concept(a_concept(), tmp_path / "c.safetensors")
    registry = Registry()
    assert "file" in registry.names("concept")
    concept = registry.create("concept", "file", {"path": str(path)})
    assert isinstance(concept, Concept) and concept.fingerprint == a_concept().fingerprint
    delta = write_delta(tmp_path / "cd")
    renamed = registry.create("concept", "file", {"path": str(delta), "token": "<v2>", "category": "dog"})
    assert (renamed.token, renamed.category) == ("<v2>", "dog")
    with pytest.raises(ConfigError, match="concept.path: missing required key"):
        registry.create("concept", "file", {}, where="concept")
