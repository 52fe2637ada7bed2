"""Convert the Housekeep human annotations (Kant et al., ECCV 2022; MIT) once into the safe files the package ships.

    python scripts/convert_housekeep.py --git-dir /path/to/yashkant/housekeep/.git [--commit HEX] [--out DIR]
    python scripts/convert_housekeep.py --npy data.npy --licence license.txt --commit HEX [--out DIR]

The source, ``cos_eor/scripts/orm/amt_data/data.npy``, is a pickled numpy object array (a dict of ``ranks``
(128 room-receptacles x 269 objects x 10 annotations, int64), ``objects`` and ``room_receptacles`` as numpy
strings). It is read here, and only here, by a restricted unpickler that admits exactly what numpy's array and
scalar reconstruction needs, each with its arguments checked: an ndarray of dtype int64 or object, a str dtype,
a str scalar. Anything else (any other global, any other dtype) is refused before it is built. Nothing in the
package ever loads a pickle: it reads what this script writes, ``blrhac_rl/_data/housekeep.npz`` (int8 ranks,
``allow_pickle=False``), ``housekeep.json`` (the names, the source's repository, commit, path and sha256, and the
npz's sha256, which :mod:`blrhac_rl.housekeep` checks on every load) and ``housekeep-LICENSE.txt``.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import os
import pickle
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np

from blrhac_rl.housekeep import DATA_DIR, LICENCE_FILE, META_FILE, NPZ_FILE, SOURCE_PATH, SOURCE_REPO
from blrhac_rl.jsonio import write_json

_LICENCE_PATH = "license.txt"
_STR_DTYPE = re.compile(r"U[0-9]{1,4}")
_RANK_BOUND = 127  # |rank| must fit int8


class _Refused(Exception):
    pass


def _ndarray_reconstruct(cls, shape, typecode):
    """numpy's ``_reconstruct(ndarray, (0,), b'b')``: an empty ndarray whose BUILD state fills it."""
    if cls is not np.ndarray or shape != (0,) or typecode != b"b":
        raise _Refused(f"_reconstruct{(cls, shape, typecode)!r}: expected (numpy.ndarray, (0,), b'b')")
    return np.ndarray.__new__(np.ndarray, shape, np.dtype(typecode))


def _dtype(spec, align, copy):
    """``numpy.dtype(spec, align, copy)`` for the three dtypes the file holds: objects, int64 and str."""
    if not isinstance(spec, str) or not (spec in ("O8", "i8") or _STR_DTYPE.fullmatch(spec)):
        raise _Refused(f"dtype {spec!r}: expected 'O8', 'i8' or a str dtype 'U<n>'")
    return np.dtype(spec, align=bool(align), copy=bool(copy))


def _scalar(dtype, data):
    """A numpy str scalar from its dtype and raw UTF-32 bytes."""
    if not isinstance(dtype, np.dtype) or dtype.kind != "U" or not isinstance(data, bytes) or len(data) > dtype.itemsize:
        raise _Refused(f"scalar{(dtype, type(data).__name__)!r}: expected a str dtype and its bytes")
    return str(np.frombuffer(data.ljust(dtype.itemsize, b"\0"), dtype=dtype)[0])


_ALLOWED = {
    ("numpy.core.multiarray", "_reconstruct"): _ndarray_reconstruct,
    ("numpy._core.multiarray", "_reconstruct"): _ndarray_reconstruct,
    ("numpy", "ndarray"): np.ndarray,
    ("numpy", "dtype"): _dtype,
    ("numpy.core.multiarray", "scalar"): _scalar,
    ("numpy._core.multiarray", "scalar"): _scalar,
}


class _NumpyOnlyUnpickler(pickle.Unpickler):
    def find_class(self, module, name):
        try:
            return _ALLOWED[(module, name)]
        except KeyError:
            raise _Refused(f"global {module}.{name}: not one numpy's array reconstruction needs") from None


def read_source(raw: bytes, what: str) -> dict:
    """The annotations in ``raw`` (the bytes of data.npy) as plain arrays, or one error naming ``what``."""
    if raw[:6] != b"\x93NUMPY" or raw[6:8] != b"\x01\x00":
        raise SystemExit(f"error: {what}: expected a version 1.0 .npy file")
    header_len = int.from_bytes(raw[8:10], "little")
    header = raw[10:10 + header_len].decode("latin1").strip()
    if header != "{'descr': '|O', 'fortran_order': False, 'shape': (), }":
        raise SystemExit(f"error: {what}: expected a 0-d object array, got the header {header}")
    try:
        top = _NumpyOnlyUnpickler(io.BytesIO(raw[10 + header_len:])).load()
    except _Refused as err:
        raise SystemExit(f"error: {what}: refused: {err}") from None
    except Exception as err:
        raise SystemExit(f"error: {what}: not a readable numpy pickle ({type(err).__name__}: {err})") from None
    if not isinstance(top, np.ndarray) or top.dtype != object or top.shape != ():
        raise SystemExit(f"error: {what}: expected a 0-d object array holding a dict")
    data = top.item()
    if not isinstance(data, dict) or set(data) != {"ranks", "objects", "room_receptacles"}:
        raise SystemExit(f"error: {what}: expected a dict of ranks, objects, room_receptacles")
    ranks, objects, receps = data["ranks"], data["objects"], data["room_receptacles"]
    if not isinstance(ranks, np.ndarray) or ranks.dtype != np.int64 or ranks.ndim != 3:
        raise SystemExit(f"error: {what}: ranks: expected a 3-d int64 array")
    if ranks.shape[:2] != (len(receps), len(objects)):
        raise SystemExit(f"error: {what}: ranks: shape {ranks.shape} does not match {len(receps)} receptacles x {len(objects)} objects")
    if np.abs(ranks).max() > _RANK_BOUND:
        raise SystemExit(f"error: {what}: ranks: expected |rank| <= {_RANK_BOUND}, got {np.abs(ranks).max()}")
    for field, names in (("objects", objects), ("room_receptacles", receps)):
        if not all(isinstance(n, str) for n in names) or len(set(names)) != len(names):
            raise SystemExit(f"error: {what}: {field}: expected unique strings")
    if not all(n.count("|") == 1 for n in receps):
        raise SystemExit(f"error: {what}: room_receptacles: expected 'room|receptacle' names")
    return {"ranks": ranks.astype(np.int8), "objects": list(objects), "room_receptacles": list(receps)}


def _atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _npz_bytes(ranks: np.ndarray) -> bytes:
    """``ranks`` as an .npz (one deflated ``ranks.npy``) with a fixed timestamp: the same ranks, the same bytes."""
    array = io.BytesIO()
    np.lib.format.write_array(array, ranks, allow_pickle=False)
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        info = zipfile.ZipInfo("ranks.npy", date_time=(1980, 1, 1, 0, 0, 0))
        info.compress_type = zipfile.ZIP_DEFLATED
        archive.writestr(info, array.getvalue())
    return buffer.getvalue()


def convert(raw: bytes, licence: str, commit: str, out: Path, what: str) -> dict:
    """Write the npz, the JSON and the licence into ``out``; returns the JSON's content."""
    if not re.fullmatch(r"[0-9a-f]{40}", commit):
        raise SystemExit(f"error: --commit: expected 40 lowercase hex digits, got {commit!r}")
    if "MIT License" not in licence or "Permission is hereby granted" not in licence:
        raise SystemExit("error: licence: expected the source's MIT licence text")
    data = read_source(raw, what)
    npz = _npz_bytes(data["ranks"])
    out.mkdir(parents=True, exist_ok=True)
    _atomic(out / NPZ_FILE, npz)
    _atomic(out / LICENCE_FILE, licence.encode())
    meta = {
        "source": {"repository": SOURCE_REPO, "commit": commit, "path": SOURCE_PATH,
                   "sha256": hashlib.sha256(raw).hexdigest(), "licence": "MIT", "licence_file": LICENCE_FILE},
        "npz_sha256": hashlib.sha256(npz).hexdigest(),
        "ranks_shape": list(data["ranks"].shape),
        "ranks_axes": ["room_receptacle", "object", "annotation"],
        "rank_meaning": "k > 0: a correct place, k-th in the annotator's order (1 = first); k < 0: misplaced; 0: implausible",
        "objects": data["objects"],
        "room_receptacles": data["room_receptacles"],
        "converted_by": "scripts/convert_housekeep.py",
    }
    write_json(out / META_FILE, meta, indent=1)
    return meta


def _git(git_dir: str, *args: str) -> bytes:
    return subprocess.run(["git", "--git-dir", git_dir, *args], check=True, capture_output=True).stdout


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--git-dir", help="a clone (or bare git dir) of yashkant/housekeep")
    parser.add_argument("--commit", help="the source commit (default: the git dir's HEAD)")
    parser.add_argument("--npy", help="data.npy itself (with --licence and --commit) instead of --git-dir")
    parser.add_argument("--licence", help="the source's license.txt (with --npy)")
    parser.add_argument("--out", default=str(DATA_DIR), help="where to write (default: the package's data folder)")
    args = parser.parse_args(argv)
    if args.git_dir:
        commit = _git(args.git_dir, "rev-parse", f"{args.commit or 'HEAD'}^{{commit}}").decode().strip()
        raw = _git(args.git_dir, "show", f"{commit}:{SOURCE_PATH}")
        licence = _git(args.git_dir, "show", f"{commit}:{_LICENCE_PATH}").decode()
        what = f"{args.git_dir}@{commit[:12]}:{SOURCE_PATH}"
    elif args.npy and args.licence and args.commit:
        raw, licence, commit, what = Path(args.npy).read_bytes(), Path(args.licence).read_text(), args.commit, args.npy
    else:
        parser.error("give --git-dir, or --npy with --licence and --commit")
    meta = convert(raw, licence, commit, Path(args.out), what)
    print(f"wrote {Path(args.out) / NPZ_FILE} ranks {tuple(meta['ranks_shape'])} from {SOURCE_REPO}@{commit[:12]} "
          f"(source sha256 {meta['source']['sha256'][:16]}..., npz sha256 {meta['npz_sha256'][:16]}...)")


if __name__ == "__main__":
    main(sys.argv[1:])
