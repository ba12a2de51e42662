"""`hcviz models list | pull | add | remove`: pretrained COCO detectors by name."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, cast

import tyro
from tyro.conf import Positional


@dataclass
class ModelsList:
    """List the registry's models and those pulled or added, with where they are and which one
    `--detector auto` takes for real data."""

    json_: Annotated[bool, tyro.conf.arg(name="json")] = False
    """Print one JSON object (`cache`, `auto`, `models`: name, pulled, path, sha256, licence, …)."""


@dataclass
class ModelsPull:
    """Download a registry model once into the cache (resumable), verified against its pinned
    sha256 (or, without a pin, loaded and its layout recognised; the sha256 is recorded and checked
    on every later load). `HCVIZ_MODEL_MIRROR=URL/` replaces the origin, keeping the file name."""

    name: Positional[Annotated[str, tyro.conf.arg(metavar="NAME")]]
    """yolox-nano, yolox-tiny, yolox-s or yolox-m."""


@dataclass
class ModelsAdd:
    """Import a model file you have (fetched by other means): a registry model's pinned checksum is
    verified; any other ONNX detector of a recognised layout becomes a custom entry."""

    name: Positional[Annotated[str, tyro.conf.arg(metavar="NAME")]]
    """The name `--detector NAME` will take (a registry name, or your own)."""
    file: Positional[Annotated[Path, tyro.conf.arg(metavar="FILE")]]
    """The ONNX file (copied into the cache; the original is left as it is)."""


@dataclass
class ModelsRemove:
    """Delete a model (its file, manifest and any partial download) from the cache."""

    name: Positional[Annotated[str, tyro.conf.arg(metavar="NAME")]]


ModelsCommand = (
    Annotated[ModelsList, tyro.conf.subcommand("list")]
    | Annotated[ModelsPull, tyro.conf.subcommand("pull")]
    | Annotated[ModelsAdd, tyro.conf.subcommand("add")]
    | Annotated[ModelsRemove, tyro.conf.subcommand("remove")]
)


def models(command: tyro.conf.OmitArgPrefixes[ModelsCommand]) -> None:
    """Pretrained COCO detectors by name (YOLOX, Apache-2.0), stored in $HCVIZ_CACHE_DIR/models/
    (default ~/.cache/hcviz/models/): `list [--json]`, `pull NAME`, `add NAME FILE`, `remove NAME`.
    `--detector auto` (the default) runs the best pulled one on real data; `--detector NAME` a
    given one."""
    from hcviz.io_util import dumps_json
    from hcviz.perception.detector import download
    from hcviz.perception.detector import models as registry

    if isinstance(command, ModelsPull):
        result = download.pull(command.name)
        man = result.manifest
        state = "already pulled" if result.already else "pulled"
        print(
            f"{command.name}: {state} {result.path} ({man.size_bytes} bytes, sha256 {man.sha256}, {man.verified})"
        )
    elif isinstance(command, ModelsAdd):
        result = download.add(command.name, command.file)
        man = result.manifest
        kind = "custom model" if man.custom else "registry model"
        print(
            f"{command.name}: added {kind} {result.path} ({man.layout} {man.input_size[1]}×{man.input_size[0]}, "
            f"{len(man.classes)} classes, sha256 {man.sha256}, {man.verified})"
        )
    elif isinstance(command, ModelsRemove):
        removed = registry.remove_model(command.name)
        print(f"{command.name}: removed {', '.join(str(p) for p in removed)}")
    else:
        report = registry.list_report()
        if command.json_:
            print(dumps_json(report, indent=2))
            return
        print(f"model cache: {report['cache']}")
        for row in cast("list[dict[str, Any]]", report["models"]):
            size = row["size_bytes"]
            size_txt = "?" if size is None else f"{'' if row['size_exact'] else '≈'}{size / 1e6:.1f} MB"
            where = row.get("path") or f"not pulled ({row['url']})"
            print(
                f"  {row['name']:<12} {'pulled' if row['pulled'] else '      '} {row['layout'] or '?':<6} "
                f"{row['input_size']}  mAP {row['coco_map'] or '?'}  {size_txt:<9} {row['licence'] or '?'}  {where}"
            )
        print(f"--detector auto on real data: {report['auto']}")
