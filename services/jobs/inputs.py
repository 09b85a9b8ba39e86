"""A job's input files as their users know them: sanitised upload names, and the check at upload time.

An upload that no reader can use is refused when it arrives (422 naming the file as the client sent
it), not minutes later in a worker with a message naming an internal path. The check parses the file
with the readers of :mod:`services.surface.formats` and makes the structural checks that loading makes
first; it does not load the distance engine, so the API process stays light (the worker's full load still
checks and repairs the surface). No web or queue code here.
"""

from __future__ import annotations

import os
import re
import warnings
from pathlib import Path, PurePosixPath
from typing import BinaryIO

from services.errors import MeshError

_UPLOAD_ID = re.compile(r"^[0-9a-f]{32}-(.+)$")
MAX_NAME = 100


def sanitised_name(filename: str | None, fallback: str) -> str:
    """A client's file name fit to show and to store.

    Its last path part; letters, digits, spaces and ``._-+,()`` only (others become ``_``); no leading dot
    or space; at most :data:`MAX_NAME` characters with its extension kept. ``fallback`` when nothing is left.
    """
    name = re.split(r"[/\\]", filename or "")[-1]
    name = "".join(c if c.isalnum() or c in "._-+,() " else "_" for c in name).strip(" .")
    if len(name) > MAX_NAME:
        suffix = PurePosixPath(name).suffix[:12]
        name = name[: MAX_NAME - len(suffix)] + suffix
    return name or fallback


def input_name(key: str, names: dict | None = None, side: str = "") -> str:
    """The name a user knows an input by: the uploaded file's name, else the stored object's own name.

    ``names`` is the job's ``{"reference": name, "actual": name}`` of files sent with it; an
    ``upload:<id>`` object carries the name in its id (``<32 hex>-<name>``).
    """
    if names and names.get(side):
        return names[side]
    base = PurePosixPath(key).name
    found = _UPLOAD_ID.match(base) if "/uploads/" in f"/{key}" else None
    return found.group(1) if found else base


def check_input_file(source: BinaryIO, name: str) -> None:
    """Refuse an uploaded input that no reader can use, naming the file as the client sent it.

    Parameters
    ----------
    source : binary file
        Open and seekable; read whole from its start, left at its start.
    name : str
        The sanitised name (:func:`sanitised_name`); its extension picks the reader.

    Raises
    ------
    MeshError
        With ``name`` as the file: an unknown extension, an empty file, one the reader cannot parse, or
        one with no usable vertices or faces, coordinates that are not 3 finite numbers, or faces naming
        vertices that do not exist.
    """
    from services.surface.cad import CAD_FORMATS, check_complete
    from services.surface.formats import CLOUD_FORMATS, MESH_FORMATS
    from services.surface.readers import read_surface

    fmt = PurePosixPath(name).suffix.lower().lstrip(".")
    known = MESH_FORMATS + CLOUD_FORMATS
    if fmt not in known:
        raise MeshError(name, f"unknown file type {PurePosixPath(name).suffix or '(no extension)'!r}: expected one of "
                        + ", ".join("." + f for f in known))
    source.seek(0, os.SEEK_END)
    if source.tell() == 0:
        raise MeshError(name, "the file is empty")
    source.seek(0)
    data = source.read()
    source.seek(0)
    if fmt == "gltf":  # its buffers are other files that an upload cannot bring: it is read when the job runs
        return
    if fmt in CAD_FORMATS:  # Open CASCADE is not loaded here: the job tessellates it; a cut file is refused now
        check_complete(Path(name), data, fmt)
        return
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            raw = read_surface(Path(name), data, fmt)
    except MeshError as exc:
        raise MeshError(name, exc.problem) from None
    except MemoryError:
        raise MeshError(name, "not enough memory to read the file (are the sizes it declares corrupt?)") from None
    except Exception as exc:  # noqa: BLE001 - any parser failure is a bad file, told in one line
        reason = (str(exc).strip().splitlines() or [""])[0][:200]
        raise MeshError(name, f"not a readable {fmt.upper()} file ({type(exc).__name__}: {reason})") from None
    _check_raw(name, raw)


def _check_raw(name: str, raw) -> None:
    import numpy as np

    vertices, faces = raw.vertices, raw.faces
    if len(vertices) == 0 or (faces is not None and len(faces) == 0):
        raise MeshError(name, "not a mesh: no vertices or faces could be read" if faces is not None
                        else "no points or faces in the file")
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise MeshError(name, f"vertices have {vertices.shape[-1]} coordinates each, expected 3 (x y z)")
    if faces is not None and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise MeshError(name, f"faces refer to vertices outside 0..{len(vertices) - 1}")
    bad = int(np.count_nonzero(~np.isfinite(vertices).all(axis=1)))
    if bad:
        raise MeshError(name, f"{bad:,} of {len(vertices):,} vertices have NaN or infinite coordinates")
