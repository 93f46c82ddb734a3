"""``gaussedit doctor --model PATH`` for ``sd-onnx`` and ``mvdream-onnx``: the export folder's checks without
loading any weights (:data:`~gaussedit.registry.ComponentSpec` ``doctor``).

* **layout**: the four graphs, their external weights and the tokenizer (:func:`~gaussedit_onnx.layout.find_export`;
  a folder that cannot be used raises its one-line ConfigError);
* **fingerprint**: what a concept and the twin cache record as the base model;
* **dtype** and **opset** of the UNet's graph (fp16 exports run the twin in float32);
* **twin**: whether every op of the graphs the torch twin runs (text encoder, UNet, VAE encoder: gradients and
  concept learning) has a converter (:data:`gaussedit_onnx.ops.OPS`); the twin's numbers are compared with
  onnxruntime's when a model is first built.
"""

from __future__ import annotations

from collections import Counter
from typing import Any

from gaussedit.diagnostics import Finding
from gaussedit_onnx.concepts import export_fingerprint
from gaussedit_onnx.layout import find_export

TWIN_GRAPHS = ("text_encoder", "unet", "vae_encoder")
"""The graphs the torch twin converts (the VAE encoder for gradients, the others for concept learning)."""


def doctor_model(config: Any) -> list[Finding]:
    """The findings of one export folder (``config.path``).

    Raises:
        ConfigError: the folder is not a usable export (one line naming what is missing).
    """
    import onnx

    from gaussedit_onnx.ops import OPS, RANDOM_OPS
    from gaussedit_onnx.twin import MAX_TESTED_OPSET, MIN_OPSET

    export = find_export(config.path, what="--model")
    labels = ", ".join(export.label(name) for name in export.models)
    findings = [Finding("model layout", "ok", f"{export.root}: {labels}, tokenizer/")]
    findings.append(Finding("model fingerprint", "ok", export_fingerprint(export)))
    graphs = {name: onnx.load(str(export.models[name]), load_external_data=False) for name in TWIN_GRAPHS}
    unet = graphs["unet"]
    inputs = {i.name: i for i in unet.graph.input}
    sample = inputs.get("sample") or next(iter(inputs.values()))
    dtype = onnx.helper.tensor_dtype_to_np_dtype(sample.type.tensor_type.elem_type).name
    opset = next((int(e.version) for e in unet.opset_import if e.domain in ("", "ai.onnx")), 0)
    findings.append(Finding("model dtype", "ok", f"{dtype} ({export.label('unet')} input {sample.name!r})"))
    if not MIN_OPSET <= opset <= MAX_TESTED_OPSET:
        findings.append(Finding("model opset", "warning", f"opset {opset}, outside the tested {MIN_OPSET}-{MAX_TESTED_OPSET}",
                                "re-export with an opset in the tested range if the twin check fails"))  # fmt: skip
    else:
        findings.append(Finding("model opset", "ok", f"{opset} (tested {MIN_OPSET}-{MAX_TESTED_OPSET})"))
    for name, graph in graphs.items():
        ops = Counter(node.op_type for node in graph.graph.node if node.domain in ("", "ai.onnx"))
        missing = sorted(op for op in ops if op not in OPS and op not in RANDOM_OPS)
        other_domains = sorted({node.domain for node in graph.graph.node if node.domain not in ("", "ai.onnx")})
        if missing or other_domains:
            what = ", ".join(missing + [f"domain {d}" for d in other_domains])
            findings.append(Finding(f"twin ({export.label(name)})", "error", f"no torch converter for {what}",
                                    "re-export the model with the standard ONNX exporter (docs/models.md)"))  # fmt: skip
        else:
            findings.append(Finding(f"twin ({export.label(name)})", "ok",
                                    f"every op converts ({sum(ops.values())} nodes, {len(ops)} op types)"))  # fmt: skip
    return findings
