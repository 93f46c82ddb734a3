"""Building blocks for real diffusion models, shared by every model plugin (ONNX, torch).

* :mod:`gaussedit.models.tokenizer`: CLIP's BPE tokenizer from an export's ``tokenizer/`` files.
* :mod:`gaussedit.models.torch_modules`: a :class:`~gaussedit.protocols.DiffusionModel` from torch modules with
  diffusers' call conventions (UNet, text encoder, VAE encoder/decoder), with full autograd.
* :mod:`gaussedit.models.prediction`: ε from ε-, v- or x0-prediction outputs.
* :mod:`gaussedit.models.mvdream`: MVDream's camera conditioning from OpenCV cameras and the scene frame.
* :mod:`gaussedit.models.tiny`: tiny Stable-Diffusion-shaped modules and tokenizer files for tests.
"""
