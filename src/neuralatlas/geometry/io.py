"""Reading triangle meshes from disk.

:func:`read_mesh` returns the mesh *as given*: vertex ``i`` of the result is
vertex ``i`` of the file (the OBJ ``v`` line ``i``, the PLY vertex ``i``), so
that keypoint indices supplied by a user refer to the same vertices. UVs are
kept per face corner (``FUV``, #F by 3 by 2) because files split vertices
along UV seams while the surface does not.
"""
from __future__ import annotations

import hashlib
import logging
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from ..errors import MeshError

__all__ = ["MeshData", "read_mesh", "SUPPORTED_EXTENSIONS", "file_sha256"]

logger = logging.getLogger(__name__)

SUPPORTED_EXTENSIONS = (".obj", ".ply", ".off", ".stl", ".glb", ".gltf")


@dataclass
class MeshData:
    """A triangle mesh as read from a file.

    Attributes
    ----------
    V : (#V, 3) float64
        Vertex positions in file order.
    F : (#F, 3) int64
        Triangles, indices into ``V``.
    FUV : (#F, 3, 2) float64 or None
        Texture coordinates of each face corner, if the file has UVs.
    texture : (H, W, C) uint8 or None
        Texture image (C = 3 or 4), if one was found.
    source : str
        Path of the file.
    sha256 : str
        Hex digest of the file's bytes (provenance).
    notes : list of str
        What the reader had to do (triangulating polygons, merging a scene).
    """

    V: np.ndarray
    F: np.ndarray
    FUV: Optional[np.ndarray] = None
    texture: Optional[np.ndarray] = None
    source: str = ""
    sha256: str = ""
    texture_source: Optional[str] = None
    notes: list = field(default_factory=list)


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _ply_header(path: Path) -> str:
    with open(path, "rb") as f:
        head = f.read(4096)
    end = head.find(b"end_header")
    return head[: end if end >= 0 else len(head)].decode("latin-1", "replace")


_INDENTED_FACE = re.compile(rb"^[ \t]+f[ \t]", re.M)


def _obj_faces_suspect(data: bytes) -> bool:
    """Cheap vectorised test: could a face line hold an index 0, a negative or non-numeric index, or < 3 corners?

    False positives only cost the exact line-by-line scan of :func:`_check_obj_faces`.
    """
    if _INDENTED_FACE.search(data):
        return True
    a = np.frombuffer(data, dtype=np.uint8)
    if a.size == 0:
        return False
    nl = a == 10
    starts = np.concatenate([[0], np.flatnonzero(nl[:-1]) + 1])
    nxt = np.minimum(starts + 1, a.size - 1)
    is_face = (a[starts] == ord("f")) & ((a[nxt] == 32) | (a[nxt] == 9)) & (starts + 1 < a.size)
    if not is_face.any():
        return False
    line = np.cumsum(nl) - nl                      # line number of every byte (a newline belongs to its line)
    body = is_face[line]
    body[starts[is_face]] = False                  # the 'f' itself
    c = a[body]
    if c.size == 0:
        return True
    ws = (c == 32) | (c == 9) | (c == 13) | (c == 10)
    digit = (c >= 48) & (c <= 57)
    if not (ws | digit | (c == 47)).all():         # '-', '#', letters, ...
        return True
    prev = np.concatenate([[32], c[:-1]])
    prev_sep = (prev == 32) | (prev == 9) | (prev == 47) | (prev == 10) | (prev == 13)
    if ((c == 48) & prev_sep).any():               # a slot starting with 0 (0, 00, 0/.., or 012)
        return True
    tok_start = ~ws & ((prev == 32) | (prev == 9) | (prev == 10) | (prev == 13))
    lid = line[body]
    per_line = np.bincount(lid[tok_start], minlength=int(line[-1]) + 1)[np.flatnonzero(is_face)]
    return bool((per_line < 3).any())


def _check_obj_faces(path: Path, *, force: bool = False) -> None:
    """Refuse face lines that trimesh would read silently wrong, naming the file and line.

    OBJ indices are 1-based (``f 0 ...`` is invalid; trimesh would take vertex −1), negative ones count back
    from the last vertex defined so far, and a face has at least 3 corners.
    """
    nv = nvt = nvn = 0
    top = [(0, 0), (0, 0), (0, 0)]           # largest positive index per slot and its line
    with open(path, "rb") as f:
        data = f.read()
    if not force and not _obj_faces_suspect(data):     # fast path: no 0, negative, non-numeric index or short face
        return
    for ln, raw in enumerate(data.split(b"\n"), 1):
        line = raw.strip()
        if not line:
            continue
        head = line[:3]
        if head.startswith(b"v "):
            nv += 1
            continue
        if head.startswith(b"vt"):
            nvt += 1
            continue
        if head.startswith(b"vn"):
            nvn += 1
            continue
        if not (line.startswith(b"f ") or line.startswith(b"f\t")):
            continue
        corners = line.split(b"#", 1)[0].split()[1:]
        if len(corners) < 3:
            raise MeshError(f"{path}:{ln}: a face needs at least 3 vertices, got {len(corners)}")
        for c in corners:
            for slot, (part, count, what) in enumerate(zip(c.split(b"/"), (nv, nvt, nvn), ("vertex", "uv", "normal"))):
                if not part and slot > 0:
                    continue
                try:
                    k = int(part)
                except ValueError:
                    raise MeshError(f"{path}:{ln}: bad face index {c.decode('latin-1')!r}") from None
                if k == 0:
                    raise MeshError(f"{path}:{ln}: {what} index 0 in a face; OBJ indices start at 1")
                if k < 0 and -k > count:
                    raise MeshError(f"{path}:{ln}: {what} index {k} refers before the first {what}")
                if k > top[slot][0]:
                    top[slot] = (k, ln)
    for (k, ln), count, what in zip(top, (nv, nvt, nvn), ("vertex", "uv", "normal")):
        if k > count:
            raise MeshError(f"{path}:{ln}: {what} index {k} out of range (the file has {count} {what} lines)")


def _load_image(path: Path) -> np.ndarray:
    from PIL import Image

    try:
        with Image.open(path) as im:
            im = im.convert("RGBA" if im.mode in ("RGBA", "LA", "P") else "RGB")
            return np.asarray(im, dtype=np.uint8).copy()
    except Exception as exc:  # PIL raises many kinds
        raise MeshError(f"{path}: cannot read texture image ({exc.__class__.__name__}: {exc})") from None


def _texture_from_visual(visual) -> Optional[np.ndarray]:
    material = getattr(visual, "material", None)
    image = getattr(material, "image", None) if material is not None else None
    if image is None and material is not None:
        image = getattr(material, "baseColorTexture", None)
    if image is None:
        return None
    try:
        im = image.convert("RGBA" if image.mode in ("RGBA", "LA", "P") else "RGB")
        return np.asarray(im, dtype=np.uint8).copy()
    except Exception:  # pragma: no cover - exotic images
        return None


def read_mesh(path: str | Path, *, texture: str | Path | None = None) -> MeshData:
    """Read a triangle mesh, keeping the file's vertex order, UVs and texture.

    Parameters
    ----------
    path
        An OBJ, PLY, OFF, STL, GLB or GLTF file. Polygons are triangulated;
        a scene (GLB/GLTF) is merged into one mesh in node order.
    texture
        Optional texture image overriding the one referenced by the file.
        Without it, the material's image is used, else a PNG next to the
        mesh named ``<stem>_texture.png`` or ``<stem>.png`` when the mesh has UVs.

    Returns
    -------
    MeshData

    Raises
    ------
    MeshError
        Missing, empty or unsupported file, no triangles (a point cloud,
        triangle strips), non-finite coordinates, indices out of range.
    """
    import trimesh

    path = Path(path)
    if not path.exists():
        raise MeshError(f"{path}: no such file")
    if path.is_dir():
        raise MeshError(f"{path}: is a directory, expected a mesh file")
    ext = path.suffix.lower()
    if ext not in SUPPORTED_EXTENSIONS:
        raise MeshError(
            f"{path}: unsupported mesh format {ext or '(no extension)'!r}; "
            f"supported: {', '.join(SUPPORTED_EXTENSIONS)}"
        )
    if path.stat().st_size == 0:
        raise MeshError(f"{path}: empty file")
    notes: list[str] = []
    if ext == ".ply":
        header = _ply_header(path)
        if "element tristrips" in header or "element strip" in header:
            raise MeshError(f"{path}: PLY triangle strips are not supported; save the mesh with a 'face' element")
        if "element face" not in header:
            raise MeshError(f"{path}: the PLY file has no faces (a point cloud?); a triangle mesh is required")

    if ext == ".obj":
        _check_obj_faces(path)

    try:
        loaded = trimesh.load(path, process=False, maintain_order=True)
    except Exception as exc:
        if ext == ".obj":
            _check_obj_faces(path, force=True)     # a message with the line, where the faces are the cause
        msg = str(exc).splitlines()[0] if str(exc) else exc.__class__.__name__
        raise MeshError(f"{path}: cannot parse as {ext[1:].upper()} ({msg})") from None

    if isinstance(loaded, trimesh.Scene):
        geoms = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)] if loaded.geometry else []
        if not geoms:
            raise MeshError(f"{path}: the file holds no triangle mesh")
        if len(geoms) > 1:
            notes.append(f"merged {len(geoms)} scene meshes into one")
        mesh = geoms[0] if len(geoms) == 1 else trimesh.util.concatenate(geoms)
    else:
        mesh = loaded
    if not isinstance(mesh, trimesh.Trimesh):
        raise MeshError(f"{path}: the file holds no triangles ({mesh.__class__.__name__}); a triangle mesh is required")

    V = np.asarray(mesh.vertices, dtype=np.float64)
    F = np.asarray(mesh.faces, dtype=np.int64)
    if V.ndim != 2 or V.shape[0] == 0:
        raise MeshError(f"{path}: the mesh has no vertices")
    if F.ndim != 2 or F.shape[0] == 0:
        raise MeshError(f"{path}: the mesh has no faces (a point cloud?); a triangle mesh is required")
    if F.shape[1] != 3:
        raise MeshError(f"{path}: faces have {F.shape[1]} corners; only triangles are supported")
    if F.min() < 0 or F.max() >= V.shape[0]:
        raise MeshError(f"{path}: face indices out of range [0, {V.shape[0]})")
    bad = ~np.isfinite(V).all(axis=1)
    if bad.any():
        raise MeshError(
            f"{path}: {int(bad.sum())} vertices have non-finite (NaN/inf) coordinates, first at index {int(np.argmax(bad))}"
        )

    FUV = None
    tex = None
    uv = getattr(mesh.visual, "uv", None) if mesh.visual is not None else None
    if uv is not None and len(uv) == len(V):
        # maintain_order=True merges UV seams; read the per-corner UVs from an
        # unmerged load, whose faces are in the same order.
        FUV = _per_corner_uv(path, V, F, notes)
        # trimesh invents a 2x2 placeholder image for an OBJ without a material
        if ext != ".obj" or b"mtllib" in path.read_bytes():
            tex = _texture_from_visual(mesh.visual)
    tex_source = None
    if texture is not None:
        tex = _load_image(Path(texture))
        tex_source = str(texture)
        if FUV is None:
            raise MeshError(f"{path}: a texture was given but the mesh has no UV coordinates")
    elif tex is None and FUV is not None:
        for cand in (path.with_name(path.stem + "_texture.png"), path.with_suffix(".png")):
            if cand.exists():
                tex = _load_image(cand)
                tex_source = str(cand)
                notes.append(f"using texture {cand.name} found next to the mesh")
                break
    return MeshData(V=V, F=F, FUV=FUV, texture=tex, source=str(path), sha256=file_sha256(path),
                    texture_source=tex_source, notes=notes)


def _per_corner_uv(path: Path, V: np.ndarray, F: np.ndarray, notes: list) -> Optional[np.ndarray]:
    import trimesh

    try:
        split = trimesh.load(path, process=False, force="mesh")
    except Exception:  # pragma: no cover - the first load succeeded
        return None
    uv = getattr(split.visual, "uv", None)
    if uv is None or len(split.faces) != len(F):
        notes.append("UVs present but could not be matched to faces; dropped")
        return None
    Fs = np.asarray(split.faces)
    if not np.allclose(np.asarray(split.vertices)[Fs], V[F]):
        notes.append("UVs present but could not be matched to faces; dropped")
        return None
    return np.asarray(uv, dtype=np.float64)[Fs]
