"""``hcviz models pull`` and ``hcviz models add``: a model into the cache, checked before it counts.

A pull streams the model's origin (:meth:`RegistryModel.origin`, ``$HCVIZ_MODEL_MIRROR`` honoured)
into ``NAME.onnx.part`` with a tqdm progress bar, resuming a partial file with an HTTP ``Range``
request; only when the file is complete and its checksum matches the pin (or, without a pin, ONNX
Runtime loads it and its layout is recognised) is it renamed to ``NAME.onnx`` and its manifest
written. Every failure is one :class:`~hcviz.errors.DetectorError` line; a refused file (checksum,
not ONNX, unknown layout, disk full) is deleted, a broken transfer keeps its ``.part`` so that the
next pull resumes it.
"""

from __future__ import annotations

import errno
import http.client
import os
import shutil
import sys
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path

from hcviz.errors import DetectorError
from hcviz.perception.detector.models import (
    CACHE_ENV,
    REGISTRY_BY_NAME,
    Manifest,
    RegistryModel,
    cache_dir,
    manifest_path,
    model_path,
    name_problem,
    partial_path,
    read_manifest,
    registry_names,
    sha256_of,
    write_manifest,
)

CHUNK = 1 << 18
TIMEOUT_S = 30.0
USER_AGENT = "hcviz-models/1"


@dataclass(frozen=True)
class PullResult:
    """What a pull or add did."""

    manifest: Manifest
    path: Path
    already: bool = False
    """The model was in the cache and verified already: nothing was transferred."""
    resumed_from: int = 0
    """Bytes of an earlier partial download the transfer continued from."""


def inspect_onnx(path: Path) -> tuple[str, tuple[int, int], tuple[str, ...]]:
    """(layout, input (h, w), class names) of an ONNX detector file: it loads in ONNX Runtime and
    its layout is recognised (:class:`~hcviz.perception.detector.onnx.OnnxDetector`), else
    DetectorError naming the file."""
    from hcviz.perception.detector.onnx import PROBE_CLASS_MAP, OnnxDetector

    det = OnnxDetector(path, class_map=PROBE_CLASS_MAP, threads=1)
    return det.layout.name, det.layout.input_hw, det.model_classes


def _os_line(path: Path, exc: OSError, doing: str) -> str:
    if exc.errno == errno.ENOSPC:
        return f"{path}: disk full while {doing}"
    if exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
        return (
            f"{path}: the model cache is not writable ({exc.strerror}); set {CACHE_ENV} to a writable folder"
        )
    return f"{path}: {exc.strerror or exc} while {doing}"


def _ensure_cache() -> Path:
    folder = cache_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".write-test.{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise DetectorError(_os_line(folder, exc, "preparing the model cache")) from None
    return folder


def _discard(*paths: Path) -> None:
    for p in paths:
        try:
            if p.is_symlink() or p.exists():
                p.unlink()
        except OSError:
            pass


def _verify_and_install(
    name: str, candidate: Path, entry: RegistryModel | None, origin: str, *, keep_source: bool
) -> Manifest:
    """Check ``candidate`` (the pin, else structure), move or copy it to ``NAME.onnx`` and write
    its manifest. A refused candidate in the cache is deleted."""
    try:
        digest = sha256_of(candidate)
        size = candidate.stat().st_size
    except OSError as exc:
        raise DetectorError(f"{candidate}: cannot read ({exc.strerror or exc})") from None
    if entry is not None and entry.sha256 is not None:
        if digest != entry.sha256:
            if not keep_source:
                _discard(candidate)
            raise DetectorError(
                f"{origin}: sha256 {digest} does not match {name}'s pinned {entry.sha256} "
                f"({size} bytes, expected {entry.size_bytes}); "
                + ("the file was removed" if not keep_source else "nothing was added")
            )
        verified = "pinned"
    else:
        verified = "recorded"
    try:
        layout, input_hw, classes = inspect_onnx(candidate)  # also for pinned files: a sane pin
    except DetectorError as exc:
        if not keep_source:
            _discard(candidate)
        raise DetectorError(f"{origin}: refused, {exc}") from None
    final = model_path(name)
    try:
        if keep_source:
            tmp = final.with_name(f".{final.name}.p{os.getpid()}.add")
            try:
                shutil.copyfile(candidate, tmp)
                os.replace(tmp, final)
            finally:
                _discard(tmp)
        else:
            os.replace(candidate, final)
        man = Manifest(
            name=name,
            sha256=digest,
            size_bytes=size,
            verified=verified,
            layout=layout,
            input_size=(int(input_hw[0]), int(input_hw[1])),
            classes=tuple(classes),
            origin=origin,
            custom=entry is None,
            coco_map=entry.coco_map if entry else None,
            licence=entry.licence if entry else None,
        )
        write_manifest(man)
    except OSError as exc:
        _discard(final, manifest_path(name))
        raise DetectorError(_os_line(final, exc, f"installing {name}")) from None
    return man


def _already(name: str) -> Manifest | None:
    """The manifest when ``name`` is in the cache and its file verifies; a broken one is removed."""
    from hcviz.perception.detector.models import model_file

    try:
        man = read_manifest(name)
        if man is None:
            return None
        model_file(name)
        return man
    except DetectorError:
        _discard(model_path(name), manifest_path(name))
        return None


def pull(name: str, *, progress: bool = True) -> PullResult:
    """Download a registry model into the cache (resuming a partial download), verified."""
    entry = REGISTRY_BY_NAME.get(name)
    if entry is None:
        custom = read_manifest(name) if not name_problem(name) else None
        if custom is not None and custom.custom:
            raise DetectorError(f"models pull: {name!r} was added from a file, it has no origin to pull")
        raise DetectorError(f"models pull: unknown model {name!r}; known models: {registry_names()}")
    man = _already(name)
    if man is not None:
        return PullResult(man, model_path(name), already=True)
    _ensure_cache()
    url = entry.origin()
    part = partial_path(name)
    offset = part.stat().st_size if part.is_file() and not part.is_symlink() else 0
    if entry.size_bytes and entry.sha256 and offset > entry.size_bytes:
        _discard(part)
        offset = 0
    complete = entry.sha256 is not None and offset == entry.size_bytes
    if not complete:
        offset = _transfer(name, url, part, offset, entry, progress)
    man = _verify_and_install(name, part, entry, url, keep_source=False)
    if man.verified == "recorded" and progress:
        print(
            f"hcviz: {name}: no pinned checksum; recorded sha256 {man.sha256} (checked on every load)",
            file=sys.stderr,
        )
    return PullResult(man, model_path(name), resumed_from=offset)


def _transfer(name: str, url: str, part: Path, offset: int, entry: RegistryModel, progress: bool) -> int:
    """Stream ``url`` into ``part`` from byte ``offset``; the offset it resumed from."""
    headers = {"User-Agent": USER_AGENT}
    if offset:
        headers["Range"] = f"bytes={offset}-"
    request = urllib.request.Request(url, headers=headers)
    advice = f"fetch the file by other means and run: hcviz models add {name} FILE"
    try:
        response = urllib.request.urlopen(request, timeout=TIMEOUT_S)  # noqa: S310 - http(s) of the registry or mirror
    except urllib.error.HTTPError as exc:
        if exc.code == 416 and offset:  # the partial file is all there is: let the checks decide
            return offset
        raise DetectorError(f"{url}: HTTP {exc.code} {exc.reason}; {advice}") from None
    except (urllib.error.URLError, OSError, http.client.HTTPException, ValueError) as exc:
        reason = getattr(exc, "reason", exc)
        raise DetectorError(f"cannot reach {url} ({reason}); {advice}") from None
    with response:
        status = getattr(response, "status", 200)
        if offset and status != 206:  # the server ignored the Range: start again
            offset = 0
        length = response.headers.get("Content-Length")
        total = offset + int(length) if length and length.isdigit() else entry.size_bytes
        done = offset
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(
                total=total, initial=offset, unit="B", unit_scale=True, unit_divisor=1024, desc=f"pull {name}"
            )
        try:
            with open(part, "ab" if offset else "wb") as fh:
                while True:
                    try:
                        chunk = response.read(CHUNK)
                    except (OSError, http.client.HTTPException) as exc:
                        fh.flush()
                        raise DetectorError(
                            f"{url}: the transfer stopped at {done} of {total or '?'} bytes "
                            f"({type(exc).__name__}); run hcviz models pull {name} again to resume"
                        ) from None
                    if not chunk:
                        break
                    fh.write(chunk)
                    done += len(chunk)
                    if bar is not None:
                        bar.update(len(chunk))
                fh.flush()
                os.fsync(fh.fileno())
        except OSError as exc:
            _discard(part)
            raise DetectorError(_os_line(part, exc, f"downloading {name}")) from None
        finally:
            if bar is not None:
                bar.close()
    if length and length.isdigit() and done < offset + int(length):
        raise DetectorError(
            f"{url}: the transfer stopped at {done} of {offset + int(length)} bytes; "
            f"run hcviz models pull {name} again to resume"
        )
    return offset


def add(name: str, file: Path) -> PullResult:
    """Import a model file the user has: a registry model's pinned checksum is verified; any other
    recognised ONNX detector becomes a custom entry with its class names."""
    problem = name_problem(name)
    if problem:
        raise DetectorError(f"models add: {problem}")
    src = Path(file).expanduser()
    if not src.is_file():
        raise DetectorError(f"{src}: not a regular file")
    entry = REGISTRY_BY_NAME.get(name)
    _ensure_cache()
    if model_path(name).exists() and src.resolve() != model_path(name).resolve():
        old = read_manifest(name)
        if old is not None and old.sha256 == sha256_of(src):
            return PullResult(old, model_path(name), already=True)
        raise DetectorError(
            f"models add: {name!r} is in the cache already ({model_path(name)}); hcviz models remove {name} first"
        )
    man = _verify_and_install(name, src, entry, f"file:{src.resolve()}", keep_source=True)
    return PullResult(man, model_path(name))
