"""gaussedit: edit 3D Gaussian Splatting scenes with text and image prompts.

Layers, bottom to top (docs/architecture.md; tests/core/test_import_layers.py checks them): foundations and configs,
the registry, cameras, scenes and protocols, I/O / samplers / renderers / runs (:mod:`gaussedit.run`), concepts,
models, guidance, the stage modules (mesh, evaluation, refine), the engine (:mod:`gaussedit.edit`), the
applications (testing kit, web editor, batches) and the CLI (:mod:`gaussedit.cli`).
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("gaussedit")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
