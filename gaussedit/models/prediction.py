"""What a denoiser predicts, turned into the ε-prediction every gaussedit component works with.

diffusers' ``scheduler_config.json`` names it ``prediction_type``: ``"epsilon"`` (SD 1.x, SD 2 base, MVDream),
``"v_prediction"`` (SD 2.x 768) or ``"sample"`` (x0). With x_t = sqrt(ᾱ) x0 + sqrt(1 − ᾱ) ε:

* v = sqrt(ᾱ) ε − sqrt(1 − ᾱ) x0, so ε = sqrt(ᾱ) v + sqrt(1 − ᾱ) x_t;
* from x0: ε = (x_t − sqrt(ᾱ) x0) / sqrt(1 − ᾱ).
"""

from __future__ import annotations

from torch import Tensor

from gaussedit.errors import ConfigError

PREDICTION_TYPES = ("epsilon", "v_prediction", "sample")


def check_prediction_type(value: str, where: str = "prediction_type") -> str:
    """``value`` if it is one of :data:`PREDICTION_TYPES`, else a ConfigError naming ``where``."""
    if value not in PREDICTION_TYPES:
        raise ConfigError(f"{where} is {value!r}; gaussedit supports {', '.join(PREDICTION_TYPES)}")
    return value


def epsilon_from_prediction(
    output: Tensor, noisy: Tensor, timesteps: Tensor, alphas_cumprod: Tensor, prediction_type: str
) -> Tensor:
    """ε from a model output.

    Shape:
        output, noisy: (B, c, h, w); timesteps: (B,) int64; alphas_cumprod: (T,) -> (B, c, h, w) in output's dtype.
    """
    if prediction_type == "epsilon":
        return output
    ab = alphas_cumprod.to(output.device)[timesteps.to(output.device)].to(output.dtype).reshape(-1, 1, 1, 1)
    if prediction_type == "v_prediction":
        return ab.sqrt() * output + (1.0 - ab).sqrt() * noisy
    if prediction_type == "sample":
        return (noisy - ab.sqrt() * output) / (1.0 - ab).sqrt()
    raise ConfigError(f"prediction_type is {prediction_type!r}; gaussedit supports {', '.join(PREDICTION_TYPES)}")
