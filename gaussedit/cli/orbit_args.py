"""The orbit of views ``gaussedit render`` writes, as flags shared with ``gaussedit select`` (whose clicks are in the
pixels of those views, so both must build the same cameras from the same flags)."""

from __future__ import annotations

import argparse
import logging
from typing import Any

from gaussedit.cli.args import finite_float
from gaussedit.errors import GaussEditError

logger = logging.getLogger(__name__)

LOW_CONFIDENCE = 0.3
"""Below this an estimated up axis is logged as a warning that suggests ``--up``."""

DEFAULT_VIEWS = 8
DEFAULT_SIZE = 256


def add_orbit_arguments(p: argparse.ArgumentParser, *, size_help: str = "orbit: image width and height in pixels") -> None:
    """``--views --size --elevation --fov --radius --up``, with ``gaussedit render``'s defaults."""
    from gaussedit.scene.up_axis import UP_CHOICES

    p.add_argument("--views", type=int, default=DEFAULT_VIEWS, help=f"orbit: number of views (default {DEFAULT_VIEWS})")
    p.add_argument("--size", type=int, default=DEFAULT_SIZE, help=f"{size_help} (default {DEFAULT_SIZE})")
    p.add_argument("--elevation", type=finite_float, default=20.0, help="orbit: elevation in degrees (default 20)")
    p.add_argument("--fov", type=finite_float, default=50.0, help="orbit: horizontal field of view in degrees")
    p.add_argument("--radius", type=finite_float, help="orbit: camera distance (default: from the scene's extent)")
    p.add_argument("--up", default="auto", choices=UP_CHOICES,
                   help="orbit: world up axis (default auto: from the cameras, else estimated from the scene)")


def check_orbit_arguments(args: argparse.Namespace) -> None:
    """The orbit flags' ranges, before anything is read.

    Raises:
        GaussEditError: one line naming the flag.
    """
    from gaussedit.render.budget import check_image_size

    if args.views < 1 or args.size < 8:
        raise GaussEditError("--views must be at least 1 and --size at least 8")
    check_image_size(args.size, args.size, what="--size", fix="choose a smaller --size")
    if not -90 <= args.elevation <= 90:
        raise GaussEditError(f"--elevation {args.elevation:g}: expected degrees in [-90, 90]")
    if not 0 < args.fov < 180:
        raise GaussEditError(f"--fov {args.fov:g}: expected degrees in (0, 180)")
    if args.radius is not None and args.radius <= 0:
        raise GaussEditError(f"--radius {args.radius:g}: expected a positive distance")


class SceneOrbit:
    """The orbit around a loaded scene that the flags describe: its up axis (``--up``, else the given cameras,
    else the scene's estimate, logged), centre and radius (``--radius``, else 1.1 times the robust extent)."""

    def __init__(self, args: argparse.Namespace, source: Any, scene: Any, *, cameras_file: str | None = None,
                 log_up: bool = True) -> None:  # fmt: skip
        import torch

        from gaussedit.cameras import load_camera_views
        from gaussedit.io.scene_source import detect_scene_up
        from gaussedit.scene.stats import robust_bounds

        self.args = args
        given = torch.stack([v.viewmat for v in load_camera_views(cameras_file)]) if cameras_file else None
        self.up = detect_scene_up(source, scene, override=args.up, cameras=given,
                                  cameras_label=f"--cameras {cameras_file}" if cameras_file else None)  # fmt: skip
        if log_up:
            weak = self.up.source in ("scene", "default") and self.up.confidence < LOW_CONFIDENCE
            log = logger.warning if weak else logger.info
            log("up axis %s%s", self.up.describe(), "; pass --up to choose another" if weak else "")
        self.center, extent = robust_bounds(scene)
        self.radius = args.radius if args.radius is not None else float(extent.norm()) * 1.1

    def cameras(self, n: int | None = None):
        """``n`` (default ``--views``) orbit cameras of ``--size`` pixels."""
        from gaussedit.cameras import orbit_views

        a = self.args
        return orbit_views(a.views if n is None else n, center=self.center, radius=self.radius,
                           elevation_deg=a.elevation, fov_deg=a.fov, width=a.size, height=a.size,
                           up_axis=self.up.axis)  # fmt: skip


__all__ = ["SceneOrbit", "add_orbit_arguments", "check_orbit_arguments"]
