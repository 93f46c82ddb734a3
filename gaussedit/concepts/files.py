"""Concept files: gaussedit's own safetensors format, and the two formats Custom Diffusion publishes.

:func:`save_concept` writes a :class:`~gaussedit.concepts.concept.Concept` as one ``safetensors`` file (no pickle);
:func:`load_concept` reads it back, or reads what Custom Diffusion's trainers write, so concepts learned elsewhere
can be used in edits. Formats, detected from the file (never from its name alone):

1. **gaussedit** (``*.safetensors``, written by :func:`save_concept`): tensors ``embedding`` (n, D) float32 and
   ``attention.<module path>`` (out, in) float32; string metadata ``format`` = :data:`FORMAT`, ``token``,
   ``category``, ``base_model``, ``fingerprint`` (:attr:`Concept.fingerprint`, checked on load) and every
   ``concept.metadata`` entry as ``meta.<key>``. The header is written with sorted keys, so the same concept always
   gives the same bytes (safetensors' own writer orders the metadata at random).
2. **Custom Diffusion** (adobe-research/custom-diffusion, ``delta.bin``): a torch pickle
   ``{"unet": {"<path>.attn2.to_k.weight": (out, in), "<path>.attn2.to_v.weight": ..., ...},
   "modifier_token": {"<new1>": (D,) or (1, D)}}``. The UNet entries are full fine-tuned weights, not deltas; the
   module path is the key without ``.weight``. Other ``attn2`` entries (``to_q``, ``to_out``, written with
   ``--freeze_model crossattn``) are not applied and are logged. Low-rank compressed deltas, a saved text encoder
   and SDXL's two-encoder embeddings are refused.
3. **diffusers** (``examples/custom_diffusion``): ``pytorch_custom_diffusion_weights.safetensors`` (or ``.bin``)
   with attention-processor keys ``<path>.attn2.processor.to_k_custom_diffusion.weight`` (mapped to
   ``<path>.attn2.to_k``; likewise ``to_v``; ``to_q``/``to_out`` keys are logged and not applied), plus the token
   embedding beside it in ``<new1>.safetensors`` (or ``<new1>.bin``): ``{"<new1>": (D,)}``, textual-inversion
   style. ``path`` may be the folder or the weights file; with several token files ``token=`` must name one.

Published files name their token ``<new1>`` and carry no category and no base model: ``token=`` renames the token
(with several tokens in one file it selects one), ``category=`` sets the category, and the base model stays ""
(unknown; applying it logs a warning).

A ``.bin`` is only ever read with ``torch.load(path, map_location="cpu", weights_only=True)``: a pickle that holds
anything besides tensors and plain containers (a callable, a custom class) is refused and nothing in it runs.
Every problem is a one-line :class:`~gaussedit.errors.ConfigError` naming the file.
"""

from __future__ import annotations

import json
import logging
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import torch
from torch import Tensor

from gaussedit.concepts.concept import Concept
from gaussedit.errors import ConfigError
from gaussedit.io.atomic import atomic_write
from gaussedit.registry.spec import BuildContext, ComponentSpec

logger = logging.getLogger(__name__)

FORMAT = "gaussedit-concept/1"
"""Value of the ``format`` metadata key of gaussedit concept files."""

DIFFUSERS_WEIGHTS = "pytorch_custom_diffusion_weights"
"""Stem of the attention-processor weights file diffusers' Custom Diffusion script writes."""

DELTA_NAME = "delta.bin"
"""File name of Custom Diffusion's (adobe) checkpoint."""

_EMBEDDING_KEY = "embedding"
_ATTENTION_PREFIX = "attention."
_META_PREFIX = "meta."
_RESERVED_METADATA = ("format", "token", "category", "base_model", "fingerprint")

_PROCESSOR_KEY = re.compile(
    r"^(?:unet\.)?(?P<layer>.+)\.processor\."
    r"(?P<proj>to_[kvq]|to_out)_custom_diffusion(?:\.\d+)?\.(?P<param>weight|bias)$"
)
_ADOBE_KV_KEY = re.compile(r"^(?P<module>.+\.attn2\.to_[kv])\.weight$")


# ---------------------------------------------------------------------------------------------------------- saving
def save_concept(concept: Concept, path: str | Path) -> Path:
    """Write ``concept`` as a gaussedit concept file (see the module docstring), atomically.

    Args:
        concept: the concept.
        path: the ``.safetensors`` file to write; its folder is created when missing.

    Returns:
        The path written. The same concept always gives the same bytes.
    """
    from safetensors.torch import save

    path = Path(path)
    tensors = {_EMBEDDING_KEY: concept.embedding.detach().to(torch.float32).contiguous().clone()}
    for module_path, weight in concept.attention.items():
        tensors[_ATTENTION_PREFIX + module_path] = weight.detach().to(torch.float32).contiguous().clone()
    metadata = {
        "format": FORMAT,
        "token": concept.token,
        "category": concept.category,
        "base_model": concept.base_model,
        "fingerprint": concept.fingerprint,
    }
    metadata.update({_META_PREFIX + key: value for key, value in sorted(concept.metadata.items())})
    payload = _canonical_safetensors(save(tensors, metadata=metadata))
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path) as f:
        f.write(payload)
    return path


def _canonical_safetensors(payload: bytes) -> bytes:
    """The same safetensors file with its JSON header keys sorted (padded with spaces to 8 bytes, as the format
    wants), so equal contents give equal bytes. The data section and its offsets are unchanged."""
    size = int.from_bytes(payload[:8], "little")
    header = json.loads(payload[8 : 8 + size].decode("utf-8"))
    text = json.dumps(header, sort_keys=True, separators=(",", ":"), ensure_ascii=False).encode("utf-8")
    text += b" " * (-len(text) % 8)
    return len(text).to_bytes(8, "little") + text + payload[8 + size :]


# --------------------------------------------------------------------------------------------------------- loading
def load_concept(path: str | Path, *, token: str | None = None, category: str | None = None) -> Concept:
    """Read a concept file of any supported format (see the module docstring).

    Args:
        path: a gaussedit ``.safetensors`` file; a Custom Diffusion ``delta.bin``; diffusers'
            ``pytorch_custom_diffusion_weights.safetensors``/``.bin``; or a folder holding one of them.
        token: the token to use instead of the file's (published files say ``<new1>``); with several tokens in
            the file(s), the one to load.
        category: the category word (published files carry none); default the file's, else "".

    Raises:
        ConfigError: one line naming the file: not found, unknown format, a pickle with objects other than
            tensors, missing token embedding, malformed tensors, unexpected structure.
    """
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"concept file {str(path)!r} not found; pass a gaussedit concept file, a Custom Diffusion "
                          "delta.bin or a diffusers Custom Diffusion folder")  # fmt: skip
    if path.is_dir():
        path = _file_in_folder(path)
    if path.suffix == ".safetensors":
        tensors, metadata = _read_safetensors(path)
        fmt = metadata.get("format", "")
        if fmt.startswith("gaussedit-concept/"):
            concept = _from_gaussedit(path, tensors, metadata)
        elif any("_custom_diffusion" in key for key in tensors):
            concept = _from_diffusers(path, tensors, token)
        else:
            raise ConfigError(_unknown_format(path, tensors))
    else:
        data = read_torch_file(path)
        if isinstance(data, Mapping) and ("unet" in data or "modifier_token" in data):
            concept = _from_delta(path, data, token)
        elif isinstance(data, Mapping) and any("_custom_diffusion" in str(key) for key in data):
            concept = _from_diffusers(path, data, token)
        else:
            raise ConfigError(_unknown_format(path, data if isinstance(data, Mapping) else {}))
    if token is not None and token != concept.token:
        concept = _rebuild(path, concept, token=token)
    if category is not None:
        concept = _rebuild(path, concept, category=category)
    return concept


def _file_in_folder(folder: Path) -> Path:
    """The concept file in ``folder``: delta.bin, diffusers' weights, or the only gaussedit ``.safetensors``."""
    found = []
    if (folder / DELTA_NAME).is_file():
        found.append(folder / DELTA_NAME)
    for suffix in (".safetensors", ".bin"):
        if (folder / (DIFFUSERS_WEIGHTS + suffix)).is_file():
            found.append(folder / (DIFFUSERS_WEIGHTS + suffix))
            break  # prefer the safetensors copy; never unpickle a .bin needlessly
    if len(found) > 1:
        raise ConfigError(f"{folder} holds both {found[0].name} and {found[1].name}; pass the file to load")
    if found:
        return found[0]
    ours = []
    for candidate in sorted(folder.glob("*.safetensors")):
        try:
            if _read_safetensors(candidate, tensors=False)[1].get("format", "").startswith("gaussedit-concept/"):
                ours.append(candidate)
        except ConfigError:
            continue
    if len(ours) == 1:
        return ours[0]
    if len(ours) > 1:
        names = ", ".join(p.name for p in ours)
        raise ConfigError(f"{folder} holds several gaussedit concept files ({names}); pass the file to load")
    raise ConfigError(f"{folder}: unknown concept format: no {DELTA_NAME}, no {DIFFUSERS_WEIGHTS}.safetensors/.bin "
                      "and no gaussedit concept file in it")  # fmt: skip


def _read_safetensors(path: Path, *, tensors: bool = True) -> tuple[dict[str, Tensor], dict[str, str]]:
    """(tensors by key, metadata) of a safetensors file (tensors {} when not asked for)."""
    from safetensors import safe_open

    try:
        with safe_open(str(path), framework="pt", device="cpu") as f:
            metadata = dict(f.metadata() or {})
            out = {key: f.get_tensor(key) for key in f.keys()} if tensors else {}
    except Exception as exc:  # safetensors raises its own error types for damaged files
        raise ConfigError(f"{path}: not a readable safetensors file ({_one_line(exc)})") from None
    return out, metadata


def read_torch_file(path: str | Path) -> Any:
    """``torch.load(path, map_location="cpu", weights_only=True)``, with one-line errors.

    Only tensors and plain containers load; a pickle holding anything else (a callable, a custom class) is refused
    before any of it runs.

    Raises:
        ConfigError: the file holds other pickled objects, or is not a readable torch file.
    """
    import pickle
    import warnings

    path = Path(path)
    try:
        with warnings.catch_warnings():  # torch's note on a raw pickle's protocol: the refusal below says it all
            warnings.filterwarnings("ignore", message="Detected pickle protocol", category=UserWarning)
            return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        if "global" in _unpickling_reason(exc).lower():  # "Unsupported global: GLOBAL getattr was not allowed"
            raise ConfigError(f"{path} holds pickled objects other than tensors and is refused (only tensors, dicts "
                              "and strings are read; nothing in it was run)") from None  # fmt: skip
        raise ConfigError(f"{path}: not a torch file of tensors that loads safely ({_unpickling_reason(exc)}); "
                          "it is refused") from None  # fmt: skip
    except Exception as exc:  # zip/stream errors of damaged files
        raise ConfigError(f"{path}: not a readable torch file ({_one_line(exc)})") from None


def _from_gaussedit(path: Path, tensors: dict[str, Tensor], metadata: dict[str, str]) -> Concept:
    if metadata.get("format") != FORMAT:
        raise ConfigError(f"{path}: concept format {metadata.get('format')!r} is not supported (this gaussedit reads "
                          f"{FORMAT!r}); upgrade gaussedit")  # fmt: skip
    if _EMBEDDING_KEY not in tensors:
        raise ConfigError(f"{path}: missing token embedding (no tensor {_EMBEDDING_KEY!r})")
    attention = {}
    for key, value in tensors.items():
        if key.startswith(_ATTENTION_PREFIX):
            attention[key[len(_ATTENTION_PREFIX) :]] = value
        elif key != _EMBEDDING_KEY:
            raise ConfigError(f"{path}: unexpected tensor {key!r} in a gaussedit concept file")
    extra = {key[len(_META_PREFIX) :]: value for key, value in metadata.items() if key.startswith(_META_PREFIX)}
    concept = _concept(
        path,
        token=metadata.get("token", ""),
        embedding=tensors[_EMBEDDING_KEY],
        category=metadata.get("category", ""),
        attention=attention,
        base_model=metadata.get("base_model", ""),
        metadata=extra,
    )
    stored = metadata.get("fingerprint")
    if stored and stored != concept.fingerprint:
        raise ConfigError(f"{path}: damaged concept file: its tensors do not match its fingerprint {stored} "
                          f"(got {concept.fingerprint}); write it again")  # fmt: skip
    return concept


def _from_delta(path: Path, data: Mapping[str, Any], token: str | None) -> Concept:
    """Custom Diffusion's (adobe) delta.bin."""
    unexpected = sorted(str(k) for k in data if k not in ("unet", "modifier_token", "text_encoder"))
    if unexpected:
        raise ConfigError(f"{path}: unexpected structure for a Custom Diffusion delta.bin: keys {unexpected} "
                          "(expected 'unet' and 'modifier_token')")  # fmt: skip
    if "text_encoder" in data:
        raise ConfigError(f"{path} also holds a fine-tuned text encoder (trained with save_text_encoder), which "
                          "gaussedit does not apply; train without it")  # fmt: skip
    unet = data.get("unet", {})
    tokens = data.get("modifier_token", {})
    for name, value in (("unet", unet), ("modifier_token", tokens)):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{path}: unexpected structure for a Custom Diffusion delta.bin: {name!r} is a "
                              f"{type(value).__name__}, expected a dict of tensors")  # fmt: skip
    attention: dict[str, Tensor] = {}
    skipped = []
    for key, value in unet.items():
        key = str(key)
        if isinstance(value, Mapping):
            raise ConfigError(f"{path}: {key!r} is a compressed (low-rank) delta, which needs the base weights; "
                              "use the uncompressed delta.bin")  # fmt: skip
        match = _ADOBE_KV_KEY.match(key)
        if match:
            attention[match.group("module")] = _tensor(path, key, value)
        elif ".attn2." in key:
            skipped.append(key)
        else:
            raise ConfigError(f"{path}: unexpected structure for a Custom Diffusion delta.bin: UNet entry {key!r} "
                              "is not a cross-attention (attn2) weight")  # fmt: skip
    _log_skipped(path, skipped)
    for name, value in tokens.items():
        if isinstance(value, (list, tuple)):
            raise ConfigError(f"{path}: token {name!r} has {len(value)} embeddings (SDXL's two text encoders); "
                              "only single-text-encoder models are supported")  # fmt: skip
    name, embedding = _pick_token(path, {str(k): v for k, v in tokens.items()}, token)
    return _concept(
        path,
        token=name,
        embedding=_tensor(path, f"modifier_token[{name!r}]", embedding),
        attention=attention,
        metadata={"source": str(path), "source_format": "custom-diffusion-delta", "source_token": name},
    )


def _from_diffusers(path: Path, data: Mapping[str, Any], token: str | None) -> Concept:
    """diffusers' pytorch_custom_diffusion_weights.* plus the token embedding file(s) beside it."""
    attention: dict[str, Tensor] = {}
    skipped = []
    for key, value in data.items():
        key = str(key)
        match = _PROCESSOR_KEY.match(key)
        if match is None:
            raise ConfigError(f"{path}: unexpected key {key!r} for diffusers' Custom Diffusion weights (expected "
                              "'<layer>.processor.to_k_custom_diffusion.weight' and the like)")  # fmt: skip
        if match.group("proj") in ("to_k", "to_v") and match.group("param") == "weight":
            attention[f"{match.group('layer')}.{match.group('proj')}"] = _tensor(path, key, value)
        else:
            skipped.append(key)
    _log_skipped(path, skipped)
    token_file = _token_file(path, token)
    if token_file.suffix == ".safetensors":
        embeddings: Mapping[str, Any] = _read_safetensors(token_file)[0]
    else:
        embeddings = read_torch_file(token_file)
        if not isinstance(embeddings, Mapping):
            raise ConfigError(f"{token_file}: expected a token embedding {{token: tensor}}, "
                              f"got a {type(embeddings).__name__}")  # fmt: skip
    wanted = token if token is not None and token in embeddings else None
    name, embedding = _pick_token(token_file, {str(k): v for k, v in embeddings.items()}, wanted)
    return _concept(
        path,
        token=name,
        embedding=_tensor(token_file, name, embedding),
        attention=attention,
        metadata={
            "source": str(path),
            "source_format": "diffusers-custom-diffusion",
            "source_token": name,
            "token_file": token_file.name,
        },
    )


def _token_file(weights: Path, token: str | None) -> Path:
    """The ``<token>.safetensors`` / ``<token>.bin`` beside diffusers' weights file (safetensors preferred)."""
    by_stem: dict[str, Path] = {}
    for candidate in sorted(weights.parent.iterdir()):
        if not candidate.is_file() or candidate.suffix not in (".safetensors", ".bin"):
            continue
        if candidate.stem == DIFFUSERS_WEIGHTS or candidate.name == DELTA_NAME:
            continue
        if candidate.stem not in by_stem or candidate.suffix == ".safetensors":
            by_stem[candidate.stem] = candidate
    if not by_stem:
        raise ConfigError(f"{weights}: missing token embedding: no <token>.safetensors or <token>.bin beside it "
                          "(diffusers' Custom Diffusion script writes e.g. '<new1>.safetensors')")  # fmt: skip
    if len(by_stem) == 1:
        return next(iter(by_stem.values()))
    if token is None or token not in by_stem:
        names = ", ".join(sorted(by_stem))
        which = "" if token is None else f"; {token!r} is not one of them"
        raise ConfigError(f"{weights.parent}: several token embedding files ({names}){which}; "
                          "name the one to load with token=")  # fmt: skip
    return by_stem[token]


def _pick_token(path: Path, tokens: dict[str, Any], token: str | None) -> tuple[str, Any]:
    """(name, embedding) of the one token in ``tokens``, or of ``token`` when there are several."""
    if not tokens:
        raise ConfigError(f"{path}: missing token embedding (the file holds no modifier token)")
    if len(tokens) == 1:
        return next(iter(tokens.items()))
    if token is None or token not in tokens:
        names = ", ".join(sorted(tokens))
        which = "" if token is None else f"; {token!r} is not one of them"
        raise ConfigError(f"{path}: several tokens ({names}){which}; name the one to load with token=")
    return token, tokens[token]


def _tensor(path: Path, name: str, value: Any) -> Tensor:
    if not isinstance(value, Tensor):
        raise ConfigError(f"{path}: malformed tensors: {name!r} is a {type(value).__name__}, not a tensor")
    if not value.is_floating_point():
        raise ConfigError(f"{path}: malformed tensors: {name!r} has dtype {value.dtype}, expected floating point")
    return value.detach().to(torch.float32)


def _concept(path: Path, **fields: Any) -> Concept:
    """A :class:`Concept`, its checks' errors prefixed with the file, and K/V widths checked against D."""
    try:
        concept = Concept(**fields)
    except ConfigError as exc:
        raise ConfigError(f"{path}: malformed tensors: {exc}") from None
    for module_path, weight in concept.attention.items():
        if weight.shape[1] != concept.dim:
            raise ConfigError(f"{path}: malformed tensors: {module_path!r} takes {weight.shape[1]} inputs but the "
                              f"token embedding has {concept.dim} channels")  # fmt: skip
    return concept


def _rebuild(path: Path, concept: Concept, **changes: str) -> Concept:
    fields = dict(
        token=concept.token,
        embedding=concept.embedding,
        category=concept.category,
        attention=concept.attention,
        base_model=concept.base_model,
        metadata=concept.metadata,
    )
    fields.update(changes)
    try:
        return Concept(**fields)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def _log_skipped(path: Path, skipped: list[str]) -> None:
    if skipped:
        logger.warning(
            "%s: %d Custom Diffusion weight(s) other than attn2 to_k/to_v are not applied (%s%s)",
            path, len(skipped), ", ".join(skipped[:3]), ", ..." if len(skipped) > 3 else "",
        )  # fmt: skip


def _unknown_format(path: Path, keys: Mapping[str, Any]) -> str:
    shown = ", ".join(repr(str(k)) for k in list(keys)[:4])
    found = f" (keys {shown}{', ...' if len(keys) > 4 else ''})" if shown else ""
    return (f"{path}: unknown concept format{found}; expected a gaussedit concept file, a Custom Diffusion "
            f"delta.bin, or diffusers' {DIFFUSERS_WEIGHTS}.safetensors")  # fmt: skip


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text[:200]}" if text else type(exc).__name__


def _unpickling_reason(exc: BaseException) -> str:
    """The useful part of torch's long weights-only message ("Unsupported operand 120")."""
    text = " ".join(str(exc).split())
    marker = "WeightsUnpickler error:"
    if marker in text:
        text = text.split(marker, 1)[1].split(" Check the documentation", 1)[0].strip()
    return text[:200] or type(exc).__name__


# -------------------------------------------------------------------------------------------------------- registry
@dataclass
class ConceptFileConfig:
    """Parameters of the built-in ``file`` concept component.

    Attributes:
        path: the concept file or folder (see :func:`load_concept`).
        token: the token to use instead of the file's (published files say ``<new1>``).
        category: the category word the concept personalises ("horse"); published files carry none.
    """

    path: str
    token: str | None = None
    category: str | None = None


def _build_file(config: ConceptFileConfig, context: BuildContext) -> Concept:
    return load_concept(config.path, token=config.token, category=config.category)


FILE_SPEC = ComponentSpec(
    kind="concept",
    description="a concept token from a file: gaussedit's, Custom Diffusion's delta.bin or diffusers' weights",
    config=ConceptFileConfig,
    build=_build_file,
)
"""Entry point ``file`` of ``gaussedit.concepts``."""
