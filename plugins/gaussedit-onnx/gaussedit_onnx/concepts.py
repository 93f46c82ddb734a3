"""Concept tokens (Custom Diffusion's V*) for ``sd-onnx`` / ``mvdream-onnx``: no graph is edited or re-exported.

A :class:`~gaussedit.concepts.concept.Concept` is a new token with a learned row of the text encoder's
token-embedding table and, optionally, fine-tuned cross-attention key/value projections of the UNet
(``...attn2.to_k`` / ``...attn2.to_v``, weights (out, in) by diffusers module path). Both are weights of the ONNX
graphs, so a concept is applied by *replacing initializers* when a session is created (onnxruntime's
``SessionOptions.add_initializer``, :class:`~gaussedit_onnx.session.OnnxSession` ``initializers=``):

* **Token table** (:func:`find_token_embedding`): found by structure, not by name: the ``Gather`` whose indices
  come from the ``input_ids`` graph input (directly or through Cast/Reshape/Unsqueeze ...) and whose data is a
  2-D float initializer (V, D). The concept's session gets the (V + 1, D) table: the original rows bit for bit,
  then the concept's row cast to the table's dtype (fp16 exports: float16). The tokenizer is a copy of the
  model's with the token added; its id must be V (the first extra row). Prompts without the token therefore give
  bit-identical conditioning; prompts with it look up the new row.
* **Cross-attention K/V** (:func:`find_cross_attention_projections`): found by node scope. The legacy TorchScript
  exporter (diffusers' and optimum's scripts) names nodes by module scope
  (``/mid_block/attentions.0/transformer_blocks.0/attn2/to_k/MatMul``) and stores a Linear without bias as
  ``MatMul(x, Wᵀ)`` with Wᵀ (in, out) an initializer (constant folding transposed it), or as
  ``MatMul(x, Transpose(W))`` / ``Gemm(x, W, transB=1)`` with W (out, in). A projection is accepted only when
  its data input is derived from the ``encoder_hidden_states`` graph input through shape-preserving ops (so it
  really projects the text, not the image features) and its weight is an initializer that nothing else reads.
  Weights are cast to the graph's dtype and laid out as the graph holds them. The optimizers that compute new
  constants from initializers (:data:`BAKING_OPTIMIZERS`: constant folding of a Transpose or Cast of the weight,
  the fp16-initializer-to-fp32 fusion of onnxruntime's CPU provider) are disabled in the concept's UNet session,
  as they would bake the graph's own weights in and the override would silently not apply; a probe run then
  checks that the output did change. The token table needs no such care: it feeds the Gather directly, and an
  ignored table could not look up the new id.
* **Training** (:meth:`OnnxConceptSupport.training_parts`): onnxruntime computes no gradients, so the pieces
  :func:`gaussedit.concepts.learn_concept` needs are torch twins of the text encoder and the UNet
  (:mod:`gaussedit_onnx.twin`, float32) evaluated with the learnable table / K/V weights as initializer
  overrides (``OnnxTwin.run(feeds, overrides=...)``), checked against onnxruntime when first built.
* **Fingerprint** (:func:`export_fingerprint`): what a concept records as its base model. It is a *fast*
  fingerprint, not a full hash: each model file contributes its path, size and first and last MiB.

One concept at a time: applying a concept to a model that already has one is refused (apply it to the base model
the export loads as). ``training_parts`` is refused for camera-conditioned (MVDream) exports, whose UNet needs
cameras that the training loop does not provide; learn the concept on the Stable Diffusion export.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor

from gaussedit.concepts.concept import Concept, ConceptTrainingParts
from gaussedit.errors import ConfigError
from gaussedit.models.prediction import epsilon_from_prediction
from gaussedit.models.tokenizer import ClipTokenizer
from gaussedit.protocols import DiffusionModel
from gaussedit_onnx.concept_graph import (
    CROSS_ATTENTION_LAYERS,
    REEXPORT_HINT,
    CrossAttentionMap,
    Projection,
    find_cross_attention_projections,
    find_token_embedding,
    module_path,
    scan_cross_attention,
)
from gaussedit_onnx.fingerprint import files_fingerprint

if TYPE_CHECKING:
    import onnx

    from gaussedit_onnx.layout import ExportFolder
    from gaussedit_onnx.models import OnnxModelConfig
    from gaussedit_onnx.twin import OnnxTwin

logger = logging.getLogger(__name__)

__all__ = [
    "CROSS_ATTENTION_LAYERS",
    "REEXPORT_HINT",
    "OnnxConceptSupport",
    "Projection",
    "export_fingerprint",
    "extend_tokenizer",
    "find_cross_attention_projections",
    "find_token_embedding",
    "module_path",
]


BAKING_OPTIMIZERS = ("ConstantFolding", "FuseFp16InitializerToFp32NodeTransformer")
"""onnxruntime graph optimizers that compute new constants from initializers; off where initializers are replaced
(unknown names are ignored by onnxruntime versions that lack them)."""

"""Bytes read from each end of a model file by :func:`export_fingerprint`."""


def _load_tensor(model_path: Path, model: onnx.ModelProto, name: str) -> np.ndarray:
    """One initializer's values (reading only its own external data when it has some)."""
    import onnx
    from onnx import external_data_helper, numpy_helper

    tensor = next(t for t in model.graph.initializer if t.name == name)
    if tensor.data_location == onnx.TensorProto.EXTERNAL and not tensor.HasField("raw_data"):
        tensor = copy.deepcopy(tensor)
        external_data_helper.load_external_data_for_tensor(tensor, str(model_path.parent))
        tensor.data_location = onnx.TensorProto.DEFAULT  # now in raw_data: onnx < 1.17's to_array would read it again
        del tensor.external_data[:]
    return numpy_helper.to_array(tensor)


def extend_tokenizer(tokenizer: ClipTokenizer, token: str, vocab: int) -> ClipTokenizer:
    """A copy of ``tokenizer`` that knows ``token`` as id ``vocab`` (the first row past a (vocab, D) table).

    Raises:
        ConfigError: the tokenizer's vocabulary is not the table's ``vocab`` rows, or the token is already in it.
    """
    if tokenizer.vocab_size != vocab:
        raise ConfigError(
            f"the tokenizer has {tokenizer.vocab_size} tokens but the text encoder's embedding table "
            f"has {vocab} rows; use the tokenizer/ folder exported with this text encoder"
        )
    extended = tokenizer.with_max_length(tokenizer.max_length)
    token_id = extended.add_token(token)
    if token_id != vocab:
        raise ConfigError(
            f"concept token {token!r} is already in the vocabulary (id {token_id}); choose a new token such as '<v1>'"
        )
    return extended


# ---------------------------------------------------------------------------------------------- fingerprint
def export_fingerprint(export: ExportFolder) -> str:
    """A fast fingerprint of an export (:func:`gaussedit_onnx.fingerprint.files_fingerprint`): its graphs and
    external weights by path, size and first/last MiB; its tokenizer files and scheduler config in full."""
    whole = [p for p in Path(export.tokenizer).rglob("*") if p.is_file()]
    scheduler = export.root / "scheduler" / "scheduler_config.json"
    if scheduler.is_file():
        whole.append(scheduler)
    return files_fingerprint(export.root, export.models.values(), whole)


# ---------------------------------------------------------------------------------------------- support
def _torch_dtype(np_dtype: Any) -> torch.dtype:
    return torch.from_numpy(np.zeros(0, dtype=np_dtype)).dtype


class OnnxConceptSupport:
    """:class:`~gaussedit.protocols.ConceptSupport` of ``sd-onnx`` / ``mvdream-onnx`` (see the module docstring).

    Args:
        export: the checked export folder the model was loaded from.
        config: the model's parameters (providers, threads, twin check tolerances).
        device: where the training twins run.

    The graphs' structure (token table, projection map) and the twins are read on first use and cached here;
    every model applied from the same base shares this object.
    """

    def __init__(self, export: ExportFolder, config: OnnxModelConfig, device: torch.device | str = "cpu") -> None:
        self.export, self.config, self.device = export, config, torch.device(device)
        self._table: tuple[str, np.ndarray] | None = None
        self._attention: CrossAttentionMap | None = None
        self._unet_graph: onnx.ModelProto | None = None  # structure only, external data not loaded
        self._text_twin: OnnxTwin | None = None
        self._unet_twin: OnnxTwin | None = None

    # ------------------------------------------------------------------------------------------ graph structure
    def _label(self, name: str) -> str:
        return self.export.label(name)

    def token_table(self) -> tuple[str, np.ndarray]:
        """(initializer name, the (V, D) table in the graph's dtype) of the text encoder."""
        if self._table is None:
            import onnx

            path = self.export.models["text_encoder"]
            graph = onnx.load(str(path), load_external_data=False)
            try:
                name = find_token_embedding(graph)
            except ConfigError as exc:
                raise ConfigError(f"{self._label('text_encoder')}: {exc}") from None
            self._table = (name, _load_tensor(path, graph, name))
        return self._table

    def attention_map(self) -> CrossAttentionMap:
        """The UNet's cross-attention projections (graph structure only; weights are not read)."""
        if self._attention is None:
            self._attention = scan_cross_attention(self._unet_structure(), self._label("unet"))
        return self._attention

    def _unet_structure(self) -> onnx.ModelProto:
        if self._unet_graph is None:
            import onnx

            self._unet_graph = onnx.load(str(self.export.models["unet"]), load_external_data=False)
        return self._unet_graph

    def _session(self, name: str, label: str, initializers: Mapping[str, np.ndarray], bake: bool = True) -> Any:
        from gaussedit_onnx.session import OnnxSession, session_options

        return OnnxSession(
            self.export.models[name],
            label=label,
            **session_options(self.config),
            initializers=initializers,
            disabled_optimizers=() if bake else BAKING_OPTIMIZERS,
        )

    # ------------------------------------------------------------------------------------------ apply
    def apply(self, model: DiffusionModel, concept: Concept) -> DiffusionModel:
        """A new model whose text encoder knows ``concept.token`` and whose UNet uses the concept's K/V weights.

        The codec, fingerprint and this support object are shared with ``model``; the UNet is shared too when the
        concept has no attention weights. Prompts without the token give bit-identical conditioning.

        Raises:
            ConfigError: ``model`` already has a concept, the embedding width or a K/V shape does not match, the
                token is already in the vocabulary, or an attention layer cannot be mapped to the UNet graph.
        """
        from gaussedit_onnx.networks import OnnxTextEncoder, OnnxUNet

        if model.concept is not None:
            raise ConfigError(
                f"model {model.name!r} already has concept {model.concept.token!r}; sd-onnx applies one "
                f"concept at a time: apply {concept.token!r} to the base model instead"
            )
        encoder, unet = model.text_encoder, model.denoiser
        if not isinstance(encoder, OnnxTextEncoder) or not isinstance(unet, OnnxUNet):
            raise ConfigError(
                f"model {model.name!r} is not an sd-onnx/mvdream-onnx model; apply the concept to the "
                "model this support was loaded with"
            )
        name, table = self.token_table()
        vocab, dim = table.shape
        what = f"concept {concept.token!r}"
        if concept.dim != dim:
            raise ConfigError(
                f"{what} has embedding width {concept.dim}, but {self._label('text_encoder')} embeds "
                f"tokens in {dim}; learn the concept on this model"
            )
        if concept.embedding.shape[0] != 1:
            raise ConfigError(
                f"{what} has {concept.embedding.shape[0]} embedding rows; sd-onnx takes one row per "
                "concept token (learn it with rows = 1)"
            )
        tokenizer = extend_tokenizer(encoder.tokenizer, concept.token, vocab)
        extended = np.concatenate([table, concept.embedding.numpy().astype(table.dtype)], axis=0)
        text_encoder = copy.copy(encoder)
        text_encoder.session = self._session(
            "text_encoder", f"{encoder.session.label} +{concept.token}", {name: extended}
        )
        text_encoder.tokenizer = tokenizer
        denoiser = unet
        if concept.attention:
            resolved = self.attention_map().resolve(concept.attention, what)
            overrides = {p.initializer: p.graph_value(w) for p, w in resolved}
            denoiser = copy.copy(unet)
            denoiser.session = self._session("unet", f"{unet.session.label} +{concept.token}", overrides, bake=False)
            self._check_override(model, denoiser.session, overrides)
            logger.info("%s: %d cross-attention projection(s) replaced in %s", what, len(resolved), unet.session.label)
        return dataclasses.replace(
            model, text_encoder=text_encoder, denoiser=denoiser, concept=concept, name=f"{model.name}+{concept.token}"
        )

    def _check_override(self, model: DiffusionModel, session: Any, overrides: Mapping[str, np.ndarray]) -> None:
        """A ConfigError when replaced weights that differ from the graph's leave the UNet's output unchanged.

        One probe batch through the base and the concept's session (see :meth:`_probe`): an onnxruntime version
        with an initializer-baking optimizer not in :data:`BAKING_OPTIMIZERS` fails here, not silently.
        """
        path, graph = self.export.models["unet"], self._unet_structure()
        if all(np.array_equal(_load_tensor(path, graph, name), value) for name, value in overrides.items()):
            return  # the concept keeps the graph's own weights: nothing to see
        feeds = self._probe(model)
        output = model.denoiser.output
        before = model.denoiser.session.run(feeds, [output])[output]
        if torch.equal(session.run(feeds, [output])[output], before):
            raise ConfigError(
                f"{session.label}: the concept's cross-attention weights did not change onnxruntime's "
                "output (a graph optimization baked the graph's own weights in); please report it, and "
                "use the concept without attention weights meanwhile"
            )

    # ------------------------------------------------------------------------------------------ twins
    def _rtol(self, dtype: Any) -> float:
        return self.config.twin_rtol_fp16 if np.dtype(dtype) == np.float16 else self.config.twin_rtol

    def text_twin(self, model: DiffusionModel) -> OnnxTwin:
        """The text encoder's torch twin (float32), checked against onnxruntime on a short prompt once."""
        if self._text_twin is None:
            from gaussedit_onnx.graph import load_model
            from gaussedit_onnx.twin import OnnxTwin
            from gaussedit_onnx.twin_check import check_twin

            encoder = model.text_encoder
            path, label = self.export.models["text_encoder"], self._label("text_encoder")
            twin = OnnxTwin(load_model(path, label=label), name=label, compute_dtype=torch.float32).to(self.device)
            if self.config.verify_twin:
                spec = encoder.session.inputs["input_ids"]
                ids = encoder.tokenizer(["a photo of a horse"] * (spec.static_batch or 1)).numpy().astype(spec.dtype)
                half = any(s.dtype == np.float16 for s in encoder.session.outputs.values())
                difference = check_twin(
                    twin, path, {"input_ids": ids}, rtol=self._rtol(np.float16 if half else np.float32)
                )
                logger.info("%s: torch twin matches onnxruntime (max relative difference %.2e)", label, difference)
            self._text_twin = twin
        return self._text_twin

    def unet_twin(self, model: DiffusionModel) -> OnnxTwin:
        """The UNet's torch twin (float32), checked against onnxruntime on a small latent batch once."""
        if self._unet_twin is None:
            from gaussedit_onnx.graph import load_model
            from gaussedit_onnx.twin import OnnxTwin
            from gaussedit_onnx.twin_check import check_twin

            unet = model.denoiser
            path, label = self.export.models["unet"], self._label("unet")
            twin = OnnxTwin(load_model(path, label=label), name=label, compute_dtype=torch.float32).to(self.device)
            if self.config.verify_twin:
                feeds = self._probe(model)
                difference = check_twin(twin, path, feeds, rtol=self._rtol(unet.sample.dtype))
                logger.info("%s: torch twin matches onnxruntime (max relative difference %.2e)", label, difference)
            self._unet_twin = twin
        return self._unet_twin

    def _probe(self, model: DiffusionModel) -> dict[str, np.ndarray]:
        unet = model.denoiser
        b = unet.batch or unet.frames
        shape = unet.sample.shape
        hidden = unet.hidden.shape
        length = hidden[1] or model.text_encoder.tokenizer.max_length
        width = hidden[2] or self.token_table()[1].shape[1]
        g = torch.Generator().manual_seed(0)
        noisy = torch.randn(b, shape[1] or 4, shape[2] or 8, shape[3] or 8, generator=g)
        cond = torch.randn(b, length, width, generator=g)
        camera = torch.zeros(b, 16) if unet.camera else None
        feeds = unet._feeds(noisy, torch.full((b,), 500, dtype=torch.int64), cond, camera)
        return {
            k: np.asarray(v.numpy() if isinstance(v, Tensor) else v).astype(unet.session.inputs[k].dtype)
            for k, v in feeds.items()
        }

    # ------------------------------------------------------------------------------------------ training parts
    def training_parts(self, model: DiffusionModel, token: str, rows: int) -> ConceptTrainingParts:
        """Differentiable torch pieces for learning a concept under ``token`` (see :class:`ConceptTrainingParts`).

        Raises:
            ConfigError: ``rows`` is not 1, the model already has a concept or is camera-conditioned, the UNet
                takes inputs beyond sample/timestep/encoder_hidden_states, or the token is already in the
                vocabulary; a twin that disagrees with onnxruntime (:class:`~gaussedit_onnx.twin.TwinMismatchError`).
        """
        from gaussedit_onnx.batching import padded, run_in_batches
        from gaussedit_onnx.networks import OnnxTextEncoder, OnnxUNet

        if rows != 1:
            raise ConfigError(f"rows is {rows}; sd-onnx learns one embedding row per concept token (rows = 1)")
        if model.concept is not None:
            raise ConfigError(
                f"model {model.name!r} already has concept {model.concept.token!r}; learn new concepts "
                "on the base model"
            )
        encoder, unet = model.text_encoder, model.denoiser
        if not isinstance(encoder, OnnxTextEncoder) or not isinstance(unet, OnnxUNet):
            raise ConfigError(
                f"model {model.name!r} is not an sd-onnx model; use the model this support was loaded with"
            )
        if unet.camera:
            raise ConfigError(
                f"{model.name} is camera-conditioned (MVDream): learning a concept needs a "
                "single-view model; learn it with sd-onnx on a Stable Diffusion export"
            )
        extra = [n for n in unet.session.inputs if n not in ("sample", "timestep", "encoder_hidden_states")]
        if extra:
            raise ConfigError(
                f"{unet.session.label} takes inputs {', '.join(extra)} besides sample, timestep and "
                "encoder_hidden_states; concept learning supports plain Stable Diffusion UNets"
            )
        name, table = self.token_table()
        vocab, dim = table.shape
        tokenizer = extend_tokenizer(encoder.tokenizer, token, vocab)
        base_table = torch.from_numpy(table.astype(np.float32))
        text_twin, unet_twin = self.text_twin(model), self.unet_twin(model)
        mapping = self.attention_map()
        if not mapping.projections:
            logger.warning(
                "%s: no cross-attention K/V projection found (%s); only the token embedding can be learned; %s",
                mapping.label,
                mapping.why_none(),
                REEXPORT_HINT,
            )
        attention = {
            p.path: p.weight(unet_twin.get_initializer(p.initializer)).clone() for p in mapping.projections.values()
        }
        ids_dtype = _torch_dtype(encoder.session.inputs["input_ids"].dtype)
        t_dtype = _torch_dtype(unet.timestep.dtype)
        device = self.device

        def encode_text(ids: Tensor, ext_table: Tensor) -> Tensor:
            if ext_table.ndim != 2 or ext_table.shape[1] != dim or ext_table.shape[0] < vocab:
                raise ConfigError(f"encode_text: table is {tuple(ext_table.shape)}; expected ({vocab} + n, {dim})")
            ids = ids.to(device=device, dtype=ids_dtype)

            def run(sel: slice, pad: int) -> Tensor:
                feeds = {"input_ids": padded(ids[sel], pad)}
                return text_twin.run(feeds, overrides={name: ext_table})[encoder.output]

            return run_in_batches(ids.shape[0], encoder.batch, run)

        def predict_noise(noisy: Tensor, timesteps: Tensor, conditioning: Tensor, weights: dict[str, Tensor]) -> Tensor:
            resolved = mapping.resolve(weights, "predict_noise")
            overrides = {p.initializer: p.graph_tensor(w) for p, w in resolved}
            ts = timesteps.reshape(-1).to(torch.int64)

            def rows_out(x: Tensor, t: Tensor, c: Tensor) -> Tensor:
                def run(sel: slice, pad: int) -> Tensor:
                    feeds = unet._feeds(padded(x[sel], pad), padded(t[sel], pad), padded(c[sel], pad), None)
                    feeds["timestep"] = feeds["timestep"].to(device=device, dtype=t_dtype)
                    return unet_twin.run(feeds, overrides=overrides)[unet.output]

                return run_in_batches(x.shape[0], unet.batch, run)

            if not unet.shared_timestep:
                out = rows_out(noisy, ts, conditioning)
            else:  # one call per distinct timestep, rows put back in their order
                outs, order = [], []
                for value in torch.unique(ts.cpu()):
                    sel = (ts.cpu() == value).nonzero().flatten().to(noisy.device)
                    outs.append(rows_out(noisy[sel], ts[sel], conditioning[sel]))
                    order.append(sel)
                out = torch.cat(outs)[torch.argsort(torch.cat(order)).to(device)]
            out = out.to(noisy.device, noisy.dtype)
            return epsilon_from_prediction(out, noisy, ts.to(noisy.device), unet.alphas_cumprod, unet.prediction_type)

        def encode_images(images: Tensor) -> Tensor:
            if model.codec is None:
                raise ConfigError(f"model {model.name!r} has no VAE; it cannot encode reference images")
            with torch.no_grad():
                return model.codec.encode(images)

        special = {encoder.tokenizer.bos_id, encoder.tokenizer.eos_id, encoder.tokenizer.pad_id}

        def init_rows(word: str) -> Tensor:
            ids = [int(i) for i in encoder.tokenizer([word])[0] if int(i) not in special]
            if not ids:
                raise ConfigError(f"init word {word!r} has no tokens of its own; use a word such as the category")
            return base_table[ids].mean(dim=0, keepdim=True).expand(rows, dim).clone()

        return ConceptTrainingParts(
            tokenizer=tokenizer,
            token_ids=torch.tensor([vocab], dtype=torch.int64),
            base_table=base_table,
            encode_text=encode_text,
            attention=attention,
            predict_noise=predict_noise,
            encode_images=encode_images,
            resolution=tuple(model.resolution),
            schedule={**model.schedule, "num_train_timesteps": model.num_train_timesteps},
            init_rows=init_rows,
        )
