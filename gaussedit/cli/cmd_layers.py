"""``gaussedit layers apply|revert|info|diff``: edits kept as layers (``layer.safetensors``, issue 26).

* ``apply SCENE L1 [L2 ...] --out OUT``: the scene with each layer applied in order, each to the scene the ones
  before it give. A layer made on another scene is refused with one line, unless ``--rebase``: its removed rows
  are then found by their values and the count of those no longer there is said.
* ``revert SCENE L1 [L2 ...] --drop Lk --out OUT``: the scene with the layers applied but the dropped ones; the
  layers after a dropped one are rebased (a layer keeps the rows it removed by their values, not the Gaussians
  themselves, so reverting starts from the base scene).
* ``info L ...``: a layer's counts, fingerprints, file size and recipe.
* ``diff A B``: what two layers share and where they differ (source, rows, added Gaussians, recipe).
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

from gaussedit.errors import GaussEditError

logger = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "layers",
        help="apply, revert, inspect and compare edit layers (layer.safetensors)",
        description="Edits as layers: every gaussedit edit writes layer.safetensors (what it removed and added, and "
        "its recipe). See docs/layers.md.",
    )
    actions = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    apply = actions.add_parser("apply", help="apply layers to a scene, in order",
                               description="Write SCENE with each LAYER applied in order.")  # fmt: skip
    revert = actions.add_parser(
        "revert", help="apply layers but the dropped ones (undo an edit, keep the later ones)",
        description="Write SCENE with the LAYERs applied except those named by --drop; the layers after a dropped "
        "one are rebased onto what the ones before them give.",
    )  # fmt: skip
    for q in (apply, revert):
        q.add_argument("scene", help="the base scene (the first layer's source)")
        q.add_argument("layers", nargs="+", metavar="LAYER", help="layer files, in the order they were made")
        q.add_argument("--out", "-o", required=True, metavar="FILE", help="scene file to write (.ply, .splat, .spz)")
        q.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    apply.add_argument("--rebase", action="store_true",
                       help="apply a layer made on another scene to the rows it removed that are still there")
    revert.add_argument("--drop", action="append", required=True, metavar="LAYER",
                        help="a layer (one of the LAYERs, by path) to leave out (repeatable)")
    info = actions.add_parser("info", help="a layer's counts, fingerprints, size and recipe")
    info.add_argument("layers", nargs="+", metavar="LAYER")
    info.add_argument("--json", action="store_true", help="print JSON")
    diff = actions.add_parser("diff", help="compare two layers")
    diff.add_argument("a", metavar="A")
    diff.add_argument("b", metavar="B")
    diff.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    return {"apply": _apply, "revert": _revert, "info": _info, "diff": _diff}[args.action](args)


def _load_all(paths: list[str]) -> list[tuple[str, Any]]:
    from gaussedit.io.layer_file import load_layer

    return [(path, load_layer(path)) for path in paths]


def _write(args: argparse.Namespace, scene: Any) -> None:
    from gaussedit.io import save_scene

    save_scene(scene, Path(args.out))
    print(f"wrote {args.out} ({len(scene)} Gaussians)")


def _check_out(args: argparse.Namespace) -> None:
    from gaussedit.cli.args import check_output_file

    check_output_file(Path(args.out), inputs=(Path(args.scene), *map(Path, args.layers)), force=args.force)


def _apply(args: argparse.Namespace) -> int:
    from gaussedit.io import load_scene
    from gaussedit.scene.layer import apply_layers

    _check_out(args)
    layers = _load_all(args.layers)
    scene = apply_layers(load_scene(args.scene), layers, rebase=args.rebase)
    _write(args, scene)
    return 0


def _revert(args: argparse.Namespace) -> int:
    from gaussedit.io import load_scene

    _check_out(args)
    given = [Path(p).resolve() for p in args.layers]
    for drop in args.drop:
        if Path(drop).resolve() not in given:
            raise GaussEditError(f"--drop {drop!r} is not one of the LAYERs; name one of: {', '.join(args.layers)}")
    dropped = {Path(d).resolve() for d in args.drop}
    scene = load_scene(args.scene)
    rebase = False
    for path, layer in _load_all(args.layers):
        if Path(path).resolve() in dropped:
            rebase = True  # every layer after a dropped one was made on a scene that is not there any more
            continue
        scene = layer.apply(scene, rebase=rebase, label=path)
    _write(args, scene)
    return 0


def _info(args: argparse.Namespace) -> int:
    from gaussedit.io.layer_file import layer_info

    infos = [layer_info(layer, Path(path)) for path, layer in _load_all(args.layers)]
    if args.json:
        print(json.dumps(infos if len(infos) > 1 else infos[0], indent=2))
        return 0
    for info in infos:
        recipe = info["recipe"]
        prompts = recipe.get("prompts") or {}
        print(f"{info['file']['path']}: {info['file']['bytes']} bytes")
        print(f"  source  {info['source']['count']} Gaussians, fingerprint {info['source']['fingerprint'][:16]}")
        print(f"  removed {info['removed']} rows, added {info['added']} Gaussians (SH degree {info['added_sh_degree']})")
        print(f"  result  {info['result']['count']} Gaussians, fingerprint {info['result']['fingerprint'][:16]}")
        if recipe:
            print(f"  recipe  pipeline {recipe.get('pipeline')!r}, seed {recipe.get('seed')}, {recipe.get('iterations')} "
                  f"iterations, roi {recipe.get('roi')}")  # fmt: skip
            for key in ("local", "global"):
                if key in prompts:
                    text = prompts[key].get("text") if isinstance(prompts[key], dict) else prompts[key]
                    print(f"          {key} prompt {text!r}")
            for role, model in (recipe.get("models") or {}).items():
                print(f"          {role} model {model.get('name')!r} {str(model.get('fingerprint'))[:16] or '(none)'}")
    return 0


def _diff(args: argparse.Namespace) -> int:
    from gaussedit.scene.layer import row_digests

    (pa, a), (pb, b) = _load_all([args.a, args.b])
    rows_a, rows_b = set(a.removed_digests.tolist()), set(b.removed_digests.tolist())
    added_a, added_b = set(row_digests(a.added).tolist()), set(row_digests(b.added).tolist())
    flat_a, flat_b = _flatten(a.recipe), _flatten(b.recipe)
    recipe = {k: [flat_a.get(k), flat_b.get(k)] for k in sorted(set(flat_a) | set(flat_b))
              if flat_a.get(k) != flat_b.get(k) and not k.startswith("versions.")}  # fmt: skip
    report = {
        "same_source": a.source_fingerprint == b.source_fingerprint,
        "removed": {"both": len(rows_a & rows_b), "only_a": len(rows_a - rows_b), "only_b": len(rows_b - rows_a)},
        "added": {"both": len(added_a & added_b), "only_a": len(added_a - added_b), "only_b": len(added_b - added_a)},
        "recipe": recipe,
    }
    if args.json:
        print(json.dumps(report, indent=2, default=str))
        return 0
    print(f"A {pa}\nB {pb}")
    print(f"source: {'the same scene' if report['same_source'] else 'different scenes'}")
    r, d = report["removed"], report["added"]
    print(f"removed rows: {r['both']} in both, {r['only_a']} only in A, {r['only_b']} only in B")
    print(f"added Gaussians: {d['both']} in both, {d['only_a']} only in A, {d['only_b']} only in B")
    if not recipe:
        print("recipe: the same")
    for key, (va, vb) in recipe.items():
        print(f"recipe {key}: {_short(va)} | {_short(vb)}")
    return 0


def _flatten(data: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(data, dict):
        out: dict[str, Any] = {}
        for k, v in data.items():
            out.update(_flatten(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: data}


def _short(value: Any) -> str:
    text = json.dumps(value, default=str)
    return text if len(text) <= 60 else text[:57] + "..."


__all__ = ["register", "run"]
