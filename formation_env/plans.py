"""Structure plans as data (docs/model.md §Plan cache): :class:`StructurePlan`, the in-memory cache
and the on-disk cache that every process shares.

- Key: a hash of the scenario's :meth:`~formation_env.scenario.Scenario.structure_key`, every config
  field the structure layer reads, the optimizer settings, the backend and the source of the
  structure layer's modules (:data:`CODE_VERSION`), so a changed input or code never reuses a plan.
- Memory: least recently used plans, at most :data:`CACHE_BYTES` bytes.
- Disk: on by default in ``$XDG_CACHE_HOME/formation_env/plans`` (``~/.cache/...`` without it).
  ``FORMATION_ENV_PLAN_CACHE`` names another directory, or turns the disk off with ``0``, ``off``,
  ``false``, ``no`` or an empty value; the env's ``plan_cache`` keyword does the same per env.
  Files are written to a temporary name and renamed (atomic: a concurrent reader sees the old file
  or the new one), an unreadable or truncated file is planned again with a warning, and the
  directory is kept under :data:`DISK_CACHE_BYTES` (``FORMATION_ENV_PLAN_CACHE_MB``), the least
  recently used plans deleted first.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import sys
import tempfile
import warnings
import zipfile
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, BinaryIO

import numpy as np
from numpy.typing import NDArray

from .config import FormationConfig

if TYPE_CHECKING:
    from .optim import SamplingSettings
    from .scenario import Scenario

FloatArray = NDArray[np.float64]


@dataclass
class StructurePlan:
    """The structure's closed-loop trajectory for a scenario.

    ``states[t]`` is the state at step t (``T + 1`` rows); ``inputs[t]`` the
    input applied at t; ``predictions[t]`` the MPC's prediction made at t
    (``(HP_ell, 7)``, states t+1..t+HP_ell); ``reached_step`` the first step at which
    the centre is within the goal radius (None if never).
    """

    states: FloatArray
    inputs: FloatArray
    predictions: FloatArray
    costs: FloatArray
    reached_step: int | None
    solve_ms: FloatArray

    @property
    def T(self) -> int:
        return len(self.inputs)

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in (self.states, self.inputs, self.predictions, self.costs, self.solve_ms))

    def predicted(self, t: int, horizon: int) -> FloatArray:
        """Structure states t+1..t+horizon predicted at step t, ``(horizon, 7)``."""
        t = min(t, self.T - 1)
        p = self.predictions[t]
        if horizon <= len(p):
            return p[:horizon]
        return np.concatenate([p, np.repeat(p[-1:], horizon - len(p), 0)], 0)


# --------------------------------------------------------------------------
# Keys
# --------------------------------------------------------------------------

_SOURCES = ("structure_mpc", "optim", "guidance", "structure_kernel", "dynamics", "costs", "geometry", "config",
            "primitives")


def _code_version() -> str:
    h = hashlib.sha256()
    for name in _SOURCES:
        h.update((Path(__file__).parent / f"{name}.py").read_bytes())
    return h.hexdigest()[:16]


#: Hash of the structure layer's source files: part of every cache key.
CODE_VERSION = _code_version()

#: Config fields the structure layer never reads (UAV layer, observation, reward).  Every
#: other field, including any added later, is part of the plan cache key.
UAV_ONLY_FIELDS = frozenset({"HP_uav", "HC_uav", "v0", "v_min", "v_max", "dalpha_max", "u1_max", "d1", "d2",
                             "l3", "l4", "neighbours", "obstacle_slots", "reward_scale", "uav_weights",
                             "comm_range", "comm_delay", "comm_loss"})


def _structure_cfg_key(cfg: FormationConfig) -> tuple:
    return tuple((f.name, getattr(cfg, f.name)) for f in dataclasses.fields(cfg) if f.name not in UAV_ONLY_FIELDS)


def plan_key(scenario: Scenario, cfg: FormationConfig, settings: SamplingSettings, backend: str = "auto") -> str:
    """Cache key: a hash of everything the plan depends on."""
    from .structure_mpc import _backend  # the planner resolves "auto"; it imports this module

    parts = (scenario.structure_key(), _structure_cfg_key(cfg), settings, _backend(backend), CODE_VERSION)
    return hashlib.sha256(repr(parts).encode()).hexdigest()[:32]


# --------------------------------------------------------------------------
# Memory
# --------------------------------------------------------------------------

CACHE_BYTES = 256 * 2**20  #: in-memory plan cache limit [bytes]


class _ByteCache:
    """Least-recently-used plans, evicted beyond :data:`CACHE_BYTES` bytes."""

    def __init__(self) -> None:
        self.plans: OrderedDict[str, StructurePlan] = OrderedDict()
        self.nbytes = 0

    def get(self, key: str) -> StructurePlan | None:
        plan = self.plans.get(key)
        if plan is not None:
            self.plans.move_to_end(key)
        return plan

    def put(self, key: str, plan: StructurePlan) -> None:
        if key in self.plans:
            return
        self.plans[key] = plan
        self.nbytes += plan.nbytes
        limit = _memory_limit()
        while self.nbytes > limit and len(self.plans) > 1:
            self.nbytes -= self.plans.popitem(last=False)[1].nbytes

    def clear(self) -> None:
        self.plans.clear()
        self.nbytes = 0


def _memory_limit() -> int:
    """:data:`CACHE_BYTES`, or the smaller value set on :mod:`formation_env.structure_mpc` (its old
    home, which re-exports it: code that lowers it there keeps working)."""
    old = sys.modules.get("formation_env.structure_mpc")
    return min(CACHE_BYTES, getattr(old, "CACHE_BYTES", CACHE_BYTES))


def _plan_bytes(plan: StructurePlan) -> int:
    return plan.nbytes


_CACHE = _ByteCache()


def clear_plan_cache() -> None:
    """Forget the plans held in memory (the disk cache stays)."""
    _CACHE.clear()


# --------------------------------------------------------------------------
# Disk
# --------------------------------------------------------------------------

CACHE_ENV = "FORMATION_ENV_PLAN_CACHE"  #: a directory, or 0/off/false/no/empty to turn the disk cache off
CACHE_MB_ENV = "FORMATION_ENV_PLAN_CACHE_MB"  #: the disk cache's size cap [MiB]
OFF = frozenset({"", "0", "off", "false", "no", "none"})
#: Default cap of the disk cache [bytes]: about 1,500 plans of the random family (0.5 to 2.5 MB each).
DISK_CACHE_BYTES = 2 * 2**30
_warned: set[str] = set()


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/formation_env/plans``, or ``~/.cache/formation_env/plans``."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "formation_env" / "plans"


def cache_dir(setting: bool | str | os.PathLike | None = None) -> Path | None:
    """The disk cache's directory, or None when it is off.

    ``setting`` (the env's ``plan_cache``): None follows ``FORMATION_ENV_PLAN_CACHE`` (unset: the
    default directory); False turns it off; True turns it on (the variable's directory, else the
    default); a path is that directory."""
    if setting is False:
        return None
    if setting is not None and setting is not True:
        if not isinstance(setting, (str, os.PathLike)):
            raise TypeError(f"plan_cache must be None, a bool or a directory path, got {setting!r:.80}")
        return None if str(setting).strip().lower() in OFF else Path(setting)
    value = os.environ.get(CACHE_ENV)
    if value is None:
        return default_cache_dir()
    if value.strip().lower() in OFF:
        return default_cache_dir() if setting is True else None
    return Path(value)


def disk_cap() -> int:
    """The disk cache's cap [bytes] (``FORMATION_ENV_PLAN_CACHE_MB``, default :data:`DISK_CACHE_BYTES`)."""
    value = os.environ.get(CACHE_MB_ENV)
    if value is None:
        return DISK_CACHE_BYTES
    try:
        mb = float(value)
    except ValueError:
        raise ValueError(f"{CACHE_MB_ENV} must be a number of MiB, got {value!r}") from None
    if not mb > 0:
        raise ValueError(f"{CACHE_MB_ENV} must be > 0 MiB, got {value!r}")
    return int(mb * 2**20)


_DEFAULT = object()


def _disk_path(key: str, root: Path | object | None = _DEFAULT) -> Path | None:
    root = cache_dir() if root is _DEFAULT else root
    return None if root is None else Path(root) / f"plan-{key}.npz"


def _disk_load(key: str, root: Path | object | None = _DEFAULT) -> StructurePlan | None:
    """The plan stored under ``key``, or None (absent, off, or unreadable: then deleted with a warning)."""
    path = _disk_path(key, root)
    if path is None:
        return None
    try:
        with np.load(path) as z:
            reached = int(z["reached"])
            plan = StructurePlan(z["states"], z["inputs"], z["predictions"], z["costs"],
                                 None if reached < 0 else reached, z["solve_ms"])
        _check_shapes(plan)
    except FileNotFoundError:
        return None
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:  # torn, truncated, foreign
        warnings.warn(f"plan cache file {path} is unreadable ({type(e).__name__}: {e}); planning it again",
                      RuntimeWarning, stacklevel=3)
        path.unlink(missing_ok=True)
        return None
    try:
        os.utime(path)  # recently used: the size cap deletes the oldest first
    except OSError:
        pass
    return plan


def _check_shapes(plan: StructurePlan) -> None:
    T = len(plan.inputs)
    ok = (plan.states.shape == (T + 1, 7) and plan.inputs.shape == (T, 5) and plan.predictions.ndim == 3
          and plan.predictions.shape[0] == T and plan.predictions.shape[2] == 7 and plan.costs.shape == (T,)
          and T >= 1 and np.all(np.isfinite(plan.states)))
    if not ok:
        raise ValueError(f"inconsistent plan arrays (states {plan.states.shape}, inputs {plan.inputs.shape}, "
                         f"predictions {plan.predictions.shape})")


def atomic_write(path: Path, data: bytes | Callable[[BinaryIO], None]) -> None:
    """Write ``data`` (bytes, or a function writing into the open file) to a temporary file beside
    ``path``, then rename it there (atomic: a concurrent reader sees the old file or the new one);
    then keep the directory under its cap.  An unwritable directory warns once."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".tmp", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as f:
                if isinstance(data, bytes):
                    f.write(data)
                else:
                    data(f)
            os.chmod(tmp, 0o644)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        _enforce_cap(path.parent, disk_cap(), path.name)
    except OSError as e:
        if str(path.parent) not in _warned:
            _warned.add(str(path.parent))
            warnings.warn(f"cannot write the plan cache in {path.parent} ({e}); plans are kept in memory only "
                          f"(set {CACHE_ENV} to another directory, or to 'off')", RuntimeWarning, stacklevel=3)


def _disk_store(key: str, plan: StructurePlan, root: Path | object | None = _DEFAULT) -> None:
    """Store the plan under ``key`` (atomically, :func:`atomic_write`)."""
    path = _disk_path(key, root)
    if path is None:
        return

    def write(f: BinaryIO) -> None:
        np.savez(f, states=plan.states, inputs=plan.inputs, predictions=plan.predictions, costs=plan.costs,
                 reached=-1 if plan.reached_step is None else plan.reached_step, solve_ms=plan.solve_ms)

    atomic_write(path, write)


def _cached_file(name: str) -> bool:
    return ((name.startswith("plan-") and name.endswith(".npz"))
            or (name.startswith("layout-") and name.endswith(".json")))


#: Per directory, the size of each cached file as this process last saw it: a file is written once
#: under its name (a rewrite, by atomic rename, holds the same plan), so only new names need a stat.
_SIZES: dict[str, dict[str, int]] = {}


def _enforce_cap(root: Path, cap: int, written: str | None = None) -> None:
    """Delete the least recently used files until the directory holds at most ``cap`` bytes.

    The total comes from one directory listing, with a stat only for the names not seen before
    and for ``written`` (the file just written): with 1000 plans in the directory a stat of every
    file cost 3.1 ms CPU per write, this 1.1 ms.  Over the cap, every file is stat'ed for its age."""
    known = _SIZES.get(str(root), {})
    seen: dict[str, int] = {}
    for entry in os.scandir(root):
        if not _cached_file(entry.name):
            continue
        size = known.get(entry.name)
        if size is None or entry.name == written:
            try:
                size = entry.stat().st_size
            except FileNotFoundError:  # deleted by another process meanwhile
                continue
        seen[entry.name] = size
    _SIZES[str(root)] = seen
    if sum(seen.values()) <= cap:
        return
    files = []
    for entry in os.scandir(root):
        if _cached_file(entry.name):
            try:
                st = entry.stat()
            except FileNotFoundError:  # deleted by another process meanwhile
                continue
            files.append((st.st_mtime, st.st_size, entry.path))
    total = sum(f[1] for f in files)
    for _, size, p in sorted(files):
        if total <= cap:
            break
        Path(p).unlink(missing_ok=True)
        seen.pop(os.path.basename(p), None)
        total -= size


def disk_usage(root: Path | None = None) -> tuple[int, int]:
    """``(files, bytes)`` of the plans and layouts in the disk cache (the default directory unless ``root``)."""
    root = cache_dir() if root is None else Path(root)
    if root is None or not root.is_dir():
        return 0, 0
    sizes = [e.stat().st_size for e in os.scandir(root) if _cached_file(e.name)]
    return len(sizes), sum(sizes)
