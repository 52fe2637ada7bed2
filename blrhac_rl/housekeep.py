"""The Housekeep human annotations (Kant et al., ECCV 2022; MIT licence), as the package ships them.

For each of 269 household objects, 10 crowd workers sorted the 128 receptacles of 17 rooms (``room|receptacle``)
into *correct* places (ranked, 1 = first), *misplaced* ones (where the object would be found untidy) and
*implausible* ones. ``ranks[r, o, j]`` is annotation j's rank of room-receptacle r for object o: k > 0 the k-th
correct place, k < 0 misplaced, 0 implausible.

``scripts/convert_housekeep.py`` converted the source once (a restricted unpickler, run by hand); the package
reads only its output: ``_data/housekeep.npz`` (int8 ranks, loaded with ``allow_pickle=False``) and
``_data/housekeep.json`` (the names and the provenance), both checked against the sha256 they were shipped with,
and ``_data/housekeep-LICENSE.txt``. A corrupted or edited file is refused in one line naming it.
"""

from __future__ import annotations

import functools
import hashlib
import io
import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .errors import ConfigError

DATA_DIR = Path(__file__).resolve().parent / "_data"
NPZ_FILE = "housekeep.npz"
META_FILE = "housekeep.json"
LICENCE_FILE = "housekeep-LICENSE.txt"
SOURCE_REPO = "yashkant/housekeep"
SOURCE_PATH = "cos_eor/scripts/orm/amt_data/data.npy"
#: The sha256 of the files shipped in the package (``load_annotations`` checks them; a new conversion updates them).
SHIPPED_SHA256 = {
    NPZ_FILE: "1a7da11a481921923e1797415d0f18ed2fe8a8b4737ace1a1f0be2da5a0df290",
    META_FILE: "1e38bbe3ff71a3cf66dd546f8daa7a0625b420e64b7e888d3a35ad4f2c435438",
    LICENCE_FILE: "5f50a345a79a82bdfeaec3aac8025735f441793393aa8d20ec4dade9729aee78",
}


#: The rooms with a shipped preset (envs/housekeep_<room>.yaml, written by scripts/housekeep_presets.py), by their
#: number of receptacles (9, 13, 14, 16): ``env=housekeep``'s order, in which the claims of growth with env size read.
HOUSEKEEP_ROOMS = ("bathroom", "bedroom", "living_room", "kitchen")
HOUSEKEEP_ENVS = tuple(f"housekeep_{room}" for room in HOUSEKEEP_ROOMS)


class HousekeepDataError(ConfigError):
    """A shipped Housekeep file is missing, corrupted or edited; the message names the file."""


@dataclass(frozen=True)
class Annotations:
    """The annotations: ``ranks`` (room-receptacles, objects, annotations) int8 and the names of each axis."""

    ranks: np.ndarray
    objects: tuple[str, ...]
    room_receptacles: tuple[str, ...]
    source: dict

    @property
    def rooms(self) -> tuple[str, ...]:
        """The rooms, in the order their receptacles come."""
        return tuple(dict.fromkeys(rr.split("|")[0] for rr in self.room_receptacles))

    def room_indices(self, room: str) -> list[int]:
        """The room-receptacle indices of ``room``."""
        rows = [i for i, rr in enumerate(self.room_receptacles) if rr.split("|")[0] == room]
        if not rows:
            raise HousekeepDataError(f"room: expected one of {list(self.rooms)}, got {room!r}")
        return rows

    def receptacle_index(self, room: str, receptacle: str) -> int:
        """The index of ``room|receptacle``."""
        try:
            return self.room_receptacles.index(f"{room}|{receptacle}")
        except ValueError:
            names = [self.room_receptacles[i].split("|")[1] for i in self.room_indices(room)]
            raise HousekeepDataError(f"receptacle: expected one of {names} in room {room!r}, got {receptacle!r}") from None

    def object_index(self, name: str) -> int:
        try:
            return self.objects.index(name)
        except ValueError:
            raise HousekeepDataError(f"object: {name!r} is not one of the {len(self.objects)} Housekeep objects") from None


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _read(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError as err:
        raise HousekeepDataError(f"Housekeep data file {str(path)!r}: cannot be read ({err.strerror})") from None


def _refuse(path: Path, why: str) -> HousekeepDataError:
    return HousekeepDataError(
        f"Housekeep data file {str(path)!r}: {why}; it is corrupted or was edited (reinstall the package, or "
        f"rerun scripts/convert_housekeep.py and update housekeep.SHIPPED_SHA256)")


@functools.lru_cache(maxsize=4)
def load_annotations(directory: str | Path = DATA_DIR, pinned: bool = True) -> Annotations:
    """The annotations in ``directory``, every file checked first.

    ``pinned``: each file's sha256 must be the one shipped (``SHIPPED_SHA256``); without it (a fresh conversion
    elsewhere) the npz must still match the sha256 its JSON records.
    """
    directory = Path(directory)
    meta_path, npz_path = directory / META_FILE, directory / NPZ_FILE
    meta_raw, npz_raw = _read(meta_path), _read(npz_path)
    if pinned:
        for path, raw in ((meta_path, meta_raw), (npz_path, npz_raw)):  # the licence is checked by the tests
            if _sha256(raw) != SHIPPED_SHA256[path.name]:
                raise _refuse(path, f"sha256 {_sha256(raw)[:16]}... is not the shipped {SHIPPED_SHA256[path.name][:16]}...")
    try:
        meta = json.loads(meta_raw.decode("utf-8"))
        objects, receps, shape = tuple(meta["objects"]), tuple(meta["room_receptacles"]), tuple(meta["ranks_shape"])
        source, npz_sha = meta["source"], meta["npz_sha256"]
    except (UnicodeDecodeError, ValueError, KeyError, TypeError) as err:
        raise _refuse(meta_path, f"not the converter's JSON ({type(err).__name__}: {err})") from None
    if _sha256(npz_raw) != npz_sha:
        raise _refuse(npz_path, f"sha256 {_sha256(npz_raw)[:16]}... is not the {str(npz_sha)[:16]}... {META_FILE} records")
    try:
        with np.load(io.BytesIO(npz_raw), allow_pickle=False) as npz:
            if set(npz.files) != {"ranks"}:
                raise _refuse(npz_path, f"expected one array 'ranks', got {sorted(npz.files)}")
            ranks = npz["ranks"]
    except (ValueError, OSError, zipfile.BadZipFile) as err:
        raise _refuse(npz_path, f"not a readable npz ({err})") from None
    if ranks.dtype != np.int8 or ranks.shape != shape or shape[:2] != (len(receps), len(objects)):
        raise _refuse(npz_path, f"expected int8 ranks of shape {shape}, got {ranks.dtype} {ranks.shape}")
    ranks.setflags(write=False)
    return Annotations(ranks, objects, receps, source)


# ---- people from the rankings ------------------------------------------------------------------------------------

#: A first choice shared by at most this many annotators (itself included) is a *minority* choice: the annotations
#: ``test_far`` people are built from (issue 41: "whose first choice at most one other person shares").
MINORITY_AT_MOST = 2


def room_ranks(data: Annotations, room: str, objects: tuple[str, ...], receptacles: tuple[str, ...]) -> np.ndarray:
    """The ranks of ``objects`` over ``room``'s ``receptacles``, shape (O, J, L) int64 (objects, annotations,
    locations): the layout a population's theta (P, O, L) is gathered from. Ranked again among ``receptacles``
    (the correct ones 1, 2, ... in the annotation's order, the misplaced ones -1, -2, ...), so that a subset of
    the room's receptacles keeps each annotation's order and its first choice is rank 1."""
    rows = [data.receptacle_index(room, name) for name in receptacles]
    cols = [data.object_index(name) for name in objects]
    ranks = data.ranks[rows][:, cols].astype(np.int64).transpose(1, 2, 0)
    out = np.zeros_like(ranks)
    for sign in (1, -1):
        value = np.where(sign * ranks > 0, sign * ranks, np.iinfo(np.int64).max)
        order = value.argsort(-1, kind="stable").argsort(-1, kind="stable") + 1  # position among the locations
        out = np.where(sign * ranks > 0, sign * order, out)
    return out


def first_choices(ranks: np.ndarray) -> np.ndarray:
    """Each annotation's first choice (the location ranked 1), shape (O, J); -1 where it ranks none correct."""
    first = (ranks == 1).argmax(-1)
    return np.where((ranks == 1).any(-1), first, -1)


def minority_annotations(ranks: np.ndarray) -> np.ndarray:
    """(O, J) bool: the annotations whose first choice at most one other annotator of the object shares."""
    first = first_choices(ranks)
    o, j = first.shape
    counts = np.zeros((o, ranks.shape[-1] + 1), dtype=np.int64)
    np.add.at(counts, (np.arange(o)[:, None].repeat(j, 1), first), 1)
    return (first >= 0) & (np.take_along_axis(counts, first, 1) <= MINORITY_AT_MOST)


@dataclass(frozen=True)
class RankUtility:
    """Ranks -> utilities: the k-th correct place ``-gamma log k``; a misplaced one ``-gamma log(K + 1) - misplaced``
    (K = the annotation's number of correct places); an implausible one ``implausible`` lower still. The correct
    places keep their order, then misplaced, then implausible, whatever the parameters (each >= 0)."""

    gamma: float = 1.0
    misplaced: float = 1.0
    implausible: float = 1.0

    def __call__(self, ranks: np.ndarray) -> np.ndarray:
        return _utility(torch.as_tensor(ranks), *(torch.tensor(v, dtype=torch.float64) for v in self.as_tuple())).numpy()

    def as_tuple(self) -> tuple[float, float, float]:
        return self.gamma, self.misplaced, self.implausible


def _utility(ranks: torch.Tensor, gamma, misplaced, implausible) -> torch.Tensor:
    correct = (ranks > 0).sum(-1, keepdim=True).clamp_min(1).double()
    below = -gamma * torch.log1p(correct) - misplaced
    return torch.where(ranks > 0, -gamma * torch.log(ranks.clamp_min(1).double()),
                       torch.where(ranks < 0, below, below - implausible))


def rank_loglik(ranks: np.ndarray, pool: np.ndarray, params: torch.Tensor) -> torch.Tensor:
    """Mean log-likelihood per annotation of the Plackett-Luce model that predicts each annotation's ordered
    correct places (first, then second among the rest, ...) from the mean utility the *other* annotations of
    its pool give every location (``params`` = log of gamma, misplaced, implausible)."""
    gamma, misplaced, implausible = params.exp()
    picked = torch.as_tensor(np.take_along_axis(ranks, pool[..., None], 1))  # (O, n, L)
    u = _utility(picked, gamma, misplaced, implausible)
    n = pool.shape[1]
    others = (u.sum(1, keepdim=True) - u) / (n - 1)  # (O, n, L): leave the annotation itself out
    # location of each rank position k = 1..Kmax; the remaining set before step k holds the ranks >= k and the rest
    kmax = int(picked.max())
    k = torch.arange(1, kmax + 1)
    chosen = picked.unsqueeze(-2) == k.view(-1, 1)  # (O, n, K, L)
    valid = chosen.any(-1)  # (O, n, K)
    remaining = (picked.unsqueeze(-2) >= k.view(-1, 1)) | (picked.unsqueeze(-2) <= 0)
    scores = others.unsqueeze(-2)
    step = (scores * chosen).sum(-1) - torch.logsumexp(scores.masked_fill(~remaining, -torch.inf), -1)
    return (step * valid).sum() / (pool.shape[0] * n)


def fit_rank_utility(ranks: np.ndarray, pool: np.ndarray) -> RankUtility:
    """The :class:`RankUtility` of largest :func:`rank_loglik` on the annotations ``pool`` (O, n) of ``ranks``
    (L-BFGS in float64 from gamma = misplaced = implausible = 1: deterministic)."""
    if pool.shape[1] < 2:
        raise HousekeepDataError(f"fit: needs at least 2 annotations per object, got {pool.shape[1]}")
    params = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.LBFGS([params], lr=1, max_iter=200, tolerance_grad=1e-9, tolerance_change=1e-12,
                            line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        loss = -rank_loglik(ranks, pool, params.clamp(-8, 8))
        loss.backward()
        return loss

    opt.step(closure)
    return RankUtility(*(float(v) for v in params.detach().clamp(-8, 8).exp()))


def allocate_annotations(
    ranks: np.ndarray, counts: dict[str, int], gen: torch.Generator, names: tuple[str, ...] | None = None
) -> dict[str, np.ndarray]:
    """Every object's annotations cut into the splits, each annotation in one split: ``test_far`` takes
    ``counts["test_far"]`` of its minority annotations, ``test`` and ``eval`` their counts of the rest, ``train``
    what remains. Returns (O, n_split) annotation indices per split (drawn from ``gen``)."""
    minority = minority_annotations(ranks)
    o, j = minority.shape
    pools = {split: [] for split in ("train", "eval", "test", "test_far")}
    for obj in range(o):
        order = torch.randperm(j, generator=gen).numpy()
        far = [a for a in order if minority[obj, a]][: counts["test_far"]]
        if len(far) < counts["test_far"] or j - len(far) < counts["test"] + counts["eval"] + 2:
            raise HousekeepDataError(
                f"object {names[obj] if names else obj!r}: {int(minority[obj].sum())} minority annotations of {j}; test_far needs "
                f"{counts['test_far']}, test and eval {counts['test'] + counts['eval']} of the rest, train at least 2")
        rest = [a for a in order if a not in far]
        pools["test_far"].append(far)
        pools["test"].append(rest[: counts["test"]])
        pools["eval"].append(rest[counts["test"]: counts["test"] + counts["eval"]])
        pools["train"].append(sorted(rest[counts["test"] + counts["eval"]:]))
    return {split: np.asarray(rows, dtype=np.int64).reshape(o, -1) for split, rows in pools.items()}


def select_objects(data: Annotations, room: str, count: int, far_annotations: int) -> tuple[str, ...]:
    """The Housekeep presets' object rule: of the objects every annotator gives a correct place in ``room`` and
    with at least ``far_annotations`` minority annotations there (``test_far`` needs them), the ``count`` for
    which ``room`` is most plausible relative to the other rooms: the largest (mean share of a room's receptacles
    marked implausible over all rooms) - (that share in ``room``), ties by name."""
    ranks = room_ranks(data, room, data.objects, receptacles(data, room))
    eligible = (ranks > 0).any(-1).all(1) & (minority_annotations(ranks).sum(1) >= far_annotations)
    implausible = np.stack([(data.ranks[data.room_indices(r)] == 0).mean(0).mean(1) for r in data.rooms])
    specific = implausible.mean(0) - implausible[data.rooms.index(room)]
    chosen = sorted(np.flatnonzero(eligible), key=lambda o: (-specific[o], data.objects[o]))[:count]
    if len(chosen) < count:
        raise HousekeepDataError(f"room {room!r}: only {len(chosen)} objects meet the rule, {count} asked for")
    return tuple(data.objects[o] for o in chosen)


def receptacles(data: Annotations, room: str) -> tuple[str, ...]:
    """Every receptacle of ``room``, in the data's order."""
    return tuple(data.room_receptacles[i].split("|")[1] for i in data.room_indices(room))
