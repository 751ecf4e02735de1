"""Point-cloud file loader: PLY (ascii, binary little/big endian), PCD (ascii, binary) and .npy.

The only module of :mod:`edge.geometry` that reads files. Returns the points as given in the file
(no unit conversion) and the colours when the file has them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edge.geometry.errors import CloudFormatError

_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}


@dataclass
class Cloud:
    points: np.ndarray  # (N, 3) float64
    colors: np.ndarray | None  # (N, 3) uint8


def _xyz_rgb(fields: dict[str, np.ndarray], path: Path) -> Cloud:
    for k in ("x", "y", "z"):
        if k not in fields:
            raise CloudFormatError(f"{path}: no '{k}' field (fields: {', '.join(fields) or 'none'})")
    pts = np.column_stack([np.asarray(fields[k], dtype=np.float64) for k in ("x", "y", "z")])
    col = None
    names = [("red", "green", "blue"), ("r", "g", "b")]
    for trio in names:
        if all(t in fields for t in trio):
            col = np.column_stack([np.asarray(fields[t]) for t in trio]).clip(0, 255).astype(np.uint8)
            break
    return Cloud(pts, col)


def read_ply(path: Path) -> Cloud:
    data = path.read_bytes()
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise CloudFormatError(f"{path}: not a PLY file (no 'ply' magic or no 'end_header')")
    nl = data.find(b"\n", end)
    header = data[:end].decode("ascii", "replace").splitlines()
    body = data[nl + 1 :]
    fmt = ""
    elements: list[tuple[str, int, list[tuple[str, str]]]] = []
    for line in header[1:]:
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format":
            fmt = tok[1]
        elif tok[0] == "element":
            elements.append((tok[1], int(tok[2]), []))
        elif tok[0] == "property":
            if not elements:
                raise CloudFormatError(f"{path}: property before any element")
            if tok[1] == "list":
                elements[-1][2].append(("list:" + tok[2] + ":" + tok[3], tok[4]))
            else:
                if tok[1] not in _PLY_TYPES:
                    raise CloudFormatError(f"{path}: unknown PLY property type {tok[1]!r}")
                elements[-1][2].append((tok[1], tok[2]))
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise CloudFormatError(f"{path}: unsupported PLY format {fmt!r}")
    if not elements or elements[0][0] != "vertex":
        raise CloudFormatError(f"{path}: the first PLY element must be 'vertex'")
    _, nvert, props = elements[0]
    if any(t.startswith("list:") for t, _ in props):
        raise CloudFormatError(f"{path}: list properties in the vertex element are not supported")
    if fmt == "ascii":
        lines = body.decode("ascii", "replace").split("\n")
        rows = [ln for ln in lines[:nvert] if ln.strip()]
        if len(rows) < nvert:
            raise CloudFormatError(f"{path}: header says {nvert} vertices, file has {len(rows)} lines")
        try:
            arr = np.array([r.split()[: len(props)] for r in rows], dtype=np.float64)
        except ValueError as exc:
            raise CloudFormatError(f"{path}: bad ASCII vertex row ({exc})") from None
        if arr.shape != (nvert, len(props)):
            raise CloudFormatError(f"{path}: vertex rows must have {len(props)} values")
        fields = {name: arr[:, k] for k, (_, name) in enumerate(props)}
    else:
        endian = "<" if fmt == "binary_little_endian" else ">"
        dt = np.dtype([(name, endian + _PLY_TYPES[t]) for t, name in props])
        need = dt.itemsize * nvert
        if len(body) < need:
            raise CloudFormatError(f"{path}: {nvert} vertices need {need} bytes, file has {len(body)}")
        rec = np.frombuffer(body, dtype=dt, count=nvert)
        fields = {name: rec[name] for name in dt.names or ()}
    return _xyz_rgb(fields, path)


def read_pcd(path: Path) -> Cloud:
    data = path.read_bytes()
    pos = 0
    meta: dict[str, list[str]] = {}
    while True:
        nl = data.find(b"\n", pos)
        if nl < 0:
            raise CloudFormatError(f"{path}: PCD header has no DATA line")
        line = data[pos:nl].decode("ascii", "replace").strip()
        pos = nl + 1
        if not line or line.startswith("#"):
            continue
        tok = line.split()
        meta[tok[0].upper()] = tok[1:]
        if tok[0].upper() == "DATA":
            break
    try:
        names = meta["FIELDS"]
        sizes = [int(v) for v in meta["SIZE"]]
        types = meta["TYPE"]
        counts = [int(v) for v in meta.get("COUNT", ["1"] * len(names))]
        npts = int(meta["POINTS"][0]) if "POINTS" in meta else int(meta["WIDTH"][0]) * int(meta["HEIGHT"][0])
    except (KeyError, ValueError, IndexError) as exc:
        raise CloudFormatError(f"{path}: incomplete PCD header ({exc})") from None
    kind = meta["DATA"][0].lower()
    if kind == "ascii":
        rows = data[pos:].decode("ascii", "replace").split()
        ncol = sum(counts)
        if len(rows) < npts * ncol:
            raise CloudFormatError(f"{path}: header says {npts} points, ASCII data is short")
        arr = np.array(rows[: npts * ncol], dtype=np.float64).reshape(npts, ncol)
        fields = {}
        col = 0
        for name, c in zip(names, counts, strict=False):
            fields[name] = arr[:, col]
            col += c
    elif kind == "binary":
        codes = {
            ("F", 4): "f4",
            ("F", 8): "f8",
            ("U", 1): "u1",
            ("U", 2): "u2",
            ("U", 4): "u4",
            ("I", 1): "i1",
            ("I", 2): "i2",
            ("I", 4): "i4",
            ("U", 8): "u8",
            ("I", 8): "i8",
        }
        try:
            dt = np.dtype(
                [
                    (f"{n}_{k}", "<" + codes[(t, s)], (c,))
                    for k, (n, s, t, c) in enumerate(zip(names, sizes, types, counts, strict=True))
                ]
            )
        except KeyError as exc:
            raise CloudFormatError(f"{path}: unsupported PCD field type {exc}") from None
        if len(data) - pos < dt.itemsize * npts:
            raise CloudFormatError(f"{path}: {npts} points need {dt.itemsize * npts} bytes of data")
        rec = np.frombuffer(data, dtype=dt, count=npts, offset=pos)
        fields = {n: rec[f"{n}_{k}"][:, 0] for k, n in enumerate(names)}
    else:
        raise CloudFormatError(f"{path}: PCD DATA {kind!r} is not supported (use ascii or binary)")
    cloud = _xyz_rgb(fields, path)
    if cloud.colors is None and "rgb" in fields:
        packed = np.asarray(fields["rgb"], dtype=np.float32).view(np.uint32)
        cloud.colors = np.column_stack([(packed >> 16) & 255, (packed >> 8) & 255, packed & 255]).astype(np.uint8)
    return cloud


def read_npy(path: Path) -> Cloud:
    try:
        arr = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as exc:
        raise CloudFormatError(f"{path}: not a readable .npy file ({exc})") from None
    if arr.dtype.names:
        return _xyz_rgb({n: arr[n] for n in arr.dtype.names}, path)
    if arr.ndim != 2 or arr.shape[1] < 3:
        raise CloudFormatError(f"{path}: .npy must hold an (N, 3) (or wider) array of x, y, z; got {arr.shape}")
    return Cloud(np.asarray(arr[:, :3], dtype=np.float64), None)


def read_cloud(path: str | Path) -> Cloud:
    """Read a PLY, PCD or .npy point cloud (by extension). Raises :class:`CloudFormatError`."""
    p = Path(path)
    if not p.is_file():
        raise CloudFormatError(f"{p}: no such file")
    ext = p.suffix.lower()
    if ext == ".ply":
        return read_ply(p)
    if ext == ".pcd":
        return read_pcd(p)
    if ext == ".npy":
        return read_npy(p)
    raise CloudFormatError(f"{p}: unknown point-cloud extension {ext!r} (use .ply, .pcd or .npy)")


def write_ply(path: str | Path, points: np.ndarray, colors: np.ndarray | None = None, *, binary: bool = True) -> None:
    """Write a PLY (for tests and tools): float32 x y z and optional uchar red green blue."""
    pts = np.asarray(points, dtype=np.float32)
    n = pts.shape[0]
    props = ["property float x", "property float y", "property float z"]
    if colors is not None:
        props += ["property uchar red", "property uchar green", "property uchar blue"]
    fmt = "binary_little_endian" if binary else "ascii"
    header = "\n".join(["ply", f"format {fmt} 1.0", f"element vertex {n}", *props, "end_header"]) + "\n"
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        if binary:
            fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
            if colors is not None:
                fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
            rec = np.zeros(n, dtype=fields)
            rec["x"], rec["y"], rec["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
            if colors is not None:
                c = np.asarray(colors, dtype=np.uint8)
                rec["red"], rec["green"], rec["blue"] = c[:, 0], c[:, 1], c[:, 2]
            fh.write(rec.tobytes())
        else:
            for k in range(n):
                row = " ".join(f"{v:.6g}" for v in pts[k])
                if colors is not None:
                    row += " " + " ".join(str(int(v)) for v in colors[k])
                fh.write((row + "\n").encode("ascii"))
