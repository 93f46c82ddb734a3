"""gaussedit-onnx: Stable Diffusion and MVDream from ONNX exports, with gradients through a torch twin.

Entry points (``gaussedit.models``): ``sd-onnx`` and ``mvdream-onnx``. See ``docs/models.md``.
"""
