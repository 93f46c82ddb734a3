"""The edit's previews: ``before.png``/``after.png`` views, ``turntable.mp4`` (before | after side by side), and the
up axis in the log and the report.

* **Preview views** (:func:`preview_cameras`): with ``edit.preview.cameras = "auto"`` and cameras that came with
  the scene (``scene.cameras``, e.g. a 3DGS training output's ``cameras.json``), ``edit.preview.views`` of them:
  those that see the ROI centre (in front of the camera, inside the middle 90% of the image), ordered by azimuth
  about the up axis and evenly chosen, rendered at ``edit.preview.width`` and the height that keeps their aspect.
  Otherwise (no cameras, none sees the ROI, ``cameras = "orbit"``) an orbit about the view sampler's up axis
  around the ROI and what stands in its footprint above and below it (:func:`preview_frame`: the whole plant
  whose pot the ROI holds, not a view cut at the ROI's top): evenly spaced azimuths at ``elevation_deg``,
  ``fov_deg``, ``radius_factor`` x that frame's radius scale.
* **Turntable** (:func:`write_turntable`): ``edit.preview.turntable_frames`` views on that orbit (whatever the
  preview views are), the input scene on the left and the edited one on the right with a 2-pixel white divider,
  at ``turntable_fps``, as H.264 ``turntable.mp4`` (:mod:`gaussedit.io.video`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import torch
from torch import Tensor

from gaussedit.cameras.camera import Cameras
from gaussedit.run.folder import TURNTABLE_FILE
from gaussedit.scene.gaussians import Gaussians

if TYPE_CHECKING:
    from gaussedit.edit.context import EditContext

logger = logging.getLogger(__name__)

DIVIDER_PX = 2
IMAGE_MARGIN = 0.05
"""The ROI centre must project this fraction of the image size inside each border for a scene camera to be used."""


@dataclass
class PreviewConfig:
    """``before.png``/``after.png``: a grid of ``views`` renders of the whole scene on an orbit around the ROI (about
    the view sampler's up axis), or from the scene's own cameras; and ``turntable.mp4``, before | after side by side
    on the same orbit (:mod:`gaussedit.edit.preview`).

    Attributes:
        views: number of views (evenly spaced azimuths, the first on the ROI's +x side).
        width, height: pixels per view (with scene cameras: ``width``, and the height that keeps their aspect).
        elevation_deg: camera elevation above the ROI centre.
        fov_deg: horizontal field of view.
        radius_factor: camera distance = factor x the framed radius scale (the ROI's, stretched over what stands
            in its footprint; :func:`preview_frame`).
        columns: views per grid row.
        cameras: ``"auto"``: ``views`` evenly chosen cameras of ``scene.cameras`` (those that see the ROI centre,
            in azimuth order) when there are any, else the orbit; ``"orbit"``: always the orbit.
        turntable: write ``turntable.mp4`` (needs the imageio-ffmpeg package).
        turntable_frames: frames of one turn.
        turntable_fps: its frame rate.
    """

    __pydantic_config__ = {"extra": "forbid"}

    views: int = 8
    width: int = 128
    height: int = 128
    elevation_deg: float = 20.0
    fov_deg: float = 50.0
    radius_factor: float = 3.2
    columns: int = 4
    cameras: Literal["auto", "orbit"] = "auto"
    turntable: bool = True
    turntable_frames: int = 24
    turntable_fps: float = 12.0


FRAME_REACH = 2.0
"""How far above and below the ROI (in ROI heights) the preview frame follows what stands in its footprint."""


def preview_frame(roi: Any, scene: Gaussians, up_axis: str) -> tuple[Tensor, float]:
    """(centre (3,), radius scale) the preview orbit frames: the ROI, stretched along the up axis over the opaque
    Gaussians standing in its footprint (the plant above a pot the ROI holds, the table under a vase), up to
    :data:`FRAME_REACH` ROI heights above and below it. The ROI alone when nothing stands there.

    The footprint: points whose projection onto the ROI centre's horizontal plane the ROI contains. Heights are the
    2nd and 98th percentiles of those with opacity >= 0.2, so floaters do not stretch the frame.
    """
    from gaussedit.scene.up_axis import axis_vector

    center = roi.center.detach().to(torch.float64).cpu()
    up = torch.tensor(axis_vector(up_axis), dtype=torch.float64)
    lo, hi = (b.detach().to(torch.float64).cpu() for b in roi.world_bounds())
    half_height = float((hi - lo).abs() @ up.abs()) / 2
    radius = float(roi.radius_scale)
    means = scene.means.detach().to(torch.float64).cpu()
    heights = (means - center) @ up
    flat = means - heights[:, None] * up
    opaque = torch.sigmoid(scene.opacity_logits.detach()).cpu() >= 0.2
    standing = roi.contains(flat.to(roi.center.dtype)).cpu() & opaque
    if int(standing.sum()) < 8 or half_height <= 0:
        return roi.center.detach(), radius
    reach = half_height * (1 + FRAME_REACH)
    found = heights[standing]
    top = min(max(float(torch.quantile(found, 0.98)), half_height), reach)
    bottom = max(min(float(torch.quantile(found, 0.02)), -half_height), -reach)
    across = max(radius**2 - half_height**2, 0.0) ** 0.5
    framed = center + up * (top + bottom) / 2
    return framed.to(roi.center), float((across**2 + ((top - bottom) / 2) ** 2) ** 0.5)


def orbit_preview_cameras(ctx: "EditContext", views: int) -> Cameras:
    """``views`` cameras on the preview orbit about the ctx's up axis, around the ROI and what stands in its
    footprint (:func:`preview_frame`)."""
    from gaussedit.cameras.orbit import orbit_views

    p = ctx.config.edit.preview
    center, scale = preview_frame(ctx.roi, ctx.input_scene, ctx.up_axis)
    return orbit_views(
        views, center=center.to(ctx.dtype), radius=p.radius_factor * scale,
        elevation_deg=p.elevation_deg, fov_deg=p.fov_deg, width=p.width, height=p.height, up_axis=ctx.up_axis,
    )  # fmt: skip


def preview_cameras(ctx: "EditContext") -> Cameras:
    """The before/after preview views (module docstring): scene cameras that see the ROI, else the orbit."""
    p = ctx.config.edit.preview
    if p.cameras == "auto" and ctx.config.scene.cameras:
        chosen = scene_preview_cameras(ctx)
        if chosen is not None:
            return chosen
    return orbit_preview_cameras(ctx, p.views)


def scene_preview_cameras(ctx: "EditContext") -> Cameras | None:
    """Up to ``edit.preview.views`` of the scene's cameras that see the ROI centre, or None (none do, or the
    cameras file cannot be read any more: a warning)."""
    from gaussedit.cameras import load_camera_views
    from gaussedit.cameras.orbit import orbit_basis
    from gaussedit.errors import GaussEditError

    cfg = ctx.config
    path = cfg.scene.cameras
    try:
        views = load_camera_views(path)
    except GaussEditError as exc:
        logger.warning("previews from an orbit: the scene's cameras are unusable (%s)", exc)
        return None
    center = ctx.roi.center.detach().cpu().to(torch.float64)
    seeing = [v for v in views if _sees(v, center)]
    if not seeing:
        logger.info("previews from an orbit: none of the %d cameras in %s sees the ROI centre", len(views), path)
        return None
    _, a0, a90 = orbit_basis(ctx.up_axis)

    def azimuth(v: Any) -> float:
        eye = torch.linalg.inv(v.viewmat.to(torch.float64))[:3, 3] - center
        return math.atan2(float(eye @ a90), float(eye @ a0)) % (2 * math.pi)

    seeing.sort(key=azimuth)
    n = min(cfg.edit.preview.views, len(seeing))
    picks = sorted(set(np.linspace(0, len(seeing), n, endpoint=False).astype(int).tolist()))
    chosen = [seeing[i] for i in picks]
    first = chosen[0]
    width = int(cfg.edit.preview.width)
    height = max(8, round(width * first.height / first.width / 2) * 2)
    Ks = []
    for v in chosen:
        K = v.K.to(torch.float64).clone()
        K[0] *= width / v.width
        K[1] *= height / v.height
        Ks.append(K)
    cams = Cameras(torch.stack([v.viewmat.to(torch.float64) for v in chosen]), torch.stack(Ks), width, height)
    logger.debug("previews from %d of the %d cameras in %s that see the ROI", n, len(seeing), path)
    return cams.to(ctx.roi.center.device, ctx.dtype)


def _sees(view: Any, center: torch.Tensor) -> bool:
    """Whether a point (3,) float64 is in front of a view and projects inside its image's middle part."""
    m = view.viewmat.to(torch.float64)
    p = m[:3, :3] @ center + m[:3, 3]
    if float(p[2]) <= 1e-9:
        return False
    K = view.K.to(torch.float64)
    u = float(K[0, 0] * p[0] / p[2] + K[0, 2])
    v = float(K[1, 1] * p[1] / p[2] + K[1, 2])
    mx, my = IMAGE_MARGIN * view.width, IMAGE_MARGIN * view.height
    return mx <= u <= view.width - mx and my <= v <= view.height - my


def turntable_frames(ctx: "EditContext", before: Any, after: Any) -> torch.Tensor:
    """(F, H, 2W + divider, 3) float frames: ``before`` | ``after`` on the preview orbit."""
    p = ctx.config.edit.preview
    cams = orbit_preview_cameras(ctx, p.turntable_frames)
    left, _ = ctx.render_views(before, cams)
    right, _ = ctx.render_views(after, cams)
    divider = torch.ones(left.shape[0], left.shape[1], DIVIDER_PX, 3, dtype=left.dtype)
    return torch.cat([left, divider, right], dim=2)


def write_turntable(ctx: "EditContext", final: Any) -> Path | None:
    """Write ``turntable.mp4`` (input | edited) to the run folder when ``edit.preview.turntable``; its path."""
    from gaussedit.io.video import write_video

    p = ctx.config.edit.preview
    if ctx.out_dir is None or not p.turntable:
        return None
    return write_video(turntable_frames(ctx, ctx.input_scene, final), ctx.out_dir / TURNTABLE_FILE,
                       fps=p.turntable_fps)  # fmt: skip


def output_names(ctx: "EditContext", scene: str, before: str, after: str) -> dict[str, str]:
    """The report's ``outputs``: the scene and previews, and the turntable when written."""
    if ctx.out_dir is None:
        return {}
    from gaussedit.run.folder import LAYER_FILE

    out = {"scene": scene, "before": before, "after": after, "layer": LAYER_FILE}
    if ctx.layer_only:
        del out["scene"]
    if ctx.config.edit.preview.turntable:
        out["turntable"] = TURNTABLE_FILE
    return out


def up_axis_report(ctx: "EditContext") -> dict[str, Any]:
    """The report's ``up_axis``: the axis the run used and where it came from (``[scene]``; "" when the run was
    configured in Python without the CLI's detection)."""
    s = ctx.config.scene
    return {"axis": ctx.up_axis, "source": s.up_source or "config", "confidence": s.up_confidence,
            "detail": s.up_detail, "preview_cameras": s.cameras or None}  # fmt: skip


def log_up_axis(ctx: "EditContext") -> None:
    """One info line with the run's up axis (a warning when an estimate is unsure, suggesting ``--up``)."""
    s = ctx.config.scene
    if not s.up_source:
        return
    confidence = f", confidence {s.up_confidence:.2f}" if s.up_confidence is not None else ""
    detail = f": {s.up_detail}" if s.up_detail else ""
    unsure = s.up_source in ("scene", "default") and (s.up_confidence or 0.0) < 0.3
    (logger.warning if unsure else logger.info)(
        "up axis %s (from the %s%s%s)%s", ctx.up_axis, s.up_source, detail, confidence,
        "; if the previews are sideways, pass --up" if unsure else "",
    )  # fmt: skip


__all__ = ["TURNTABLE_FILE", "log_up_axis", "output_names", "preview_cameras", "turntable_frames",
           "up_axis_report", "write_turntable"]  # fmt: skip
