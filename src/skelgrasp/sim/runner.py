"""Run a benchmark: many independent (round, strategy) tasks, on disk as they finish.

Layout of an output folder::

    OUT/config.json            what was asked (checked again by --resume)
    OUT/rounds/rNNNN_<strategy>.json   one finished (round, strategy) each, written atomically
    OUT/failures/*.png         pictures of a few failed attempts
    OUT/results.json, grasps.csv, report.md, *.png   rebuilt from rounds/ at the end

A task's result depends only on the config, the round index and the strategy, so runs
in one process, in ``--workers`` processes or on a Ray cluster give the same files
(wall-clock timings aside, which stay in rounds/*.json and report.md only).
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from ..core.errors import InputError
from ..eval.store import refuse_other_settings
from ..io.atomic import write_atomic
from .config import SCENARIOS, CameraConfig, SceneConfig, SimConfig, check_bin_options
from .protocol import ObjectSource, RoundResult

__all__ = [
    "BenchSpec",
    "pending_tasks",
    "prepare_folder",
    "progress_bar",
    "run_benchmark",
    "run_task",
]

STRATEGY_CHOICES = ("skeleton", "centroid", "pca", "paper")


@dataclass(frozen=True)
class BenchSpec:
    """What a benchmark run computes (not how it is executed).

    ``urdf_names`` are the object names of ``urdfs`` (:func:`~.urdf.urdf_names`);
    ``max_consecutive_failures`` overrides :attr:`SimConfig.max_consecutive_failures`.
    ``scene`` and ``camera`` are the simulator's (a dense bin, a tilted camera:
    ``bin`` only), ``noise`` overriding ``camera.noise``; they are recorded under
    ``"sim"`` in :meth:`to_dict`.
    """

    scenario: str
    objects: str
    rounds: int
    objects_per_round: int
    strategies: tuple[str, ...]
    seed: int
    urdfs: tuple[str, ...] = ()
    noise: bool = True
    max_pictures_per_round: int = 1
    settings: tuple[tuple[str, Any], ...] = ()
    urdf_names: tuple[str, ...] = ()
    max_consecutive_failures: int = SimConfig.max_consecutive_failures
    scene: SceneConfig = field(default_factory=SceneConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)

    def __post_init__(self) -> None:
        if self.scenario not in SCENARIOS:
            raise InputError(
                f"--scenario must be one of {', '.join(SCENARIOS)}; got {self.scenario!r}"
            )  # noqa: E501
        if self.rounds < 1:
            raise InputError(f"--rounds must be at least 1, got {self.rounds}")
        if self.objects_per_round < 1:
            raise InputError(
                f"--objects-per-round must be at least 1, got {self.objects_per_round}"
            )  # noqa: E501
        for s in self.strategies:
            if s not in STRATEGY_CHOICES:
                raise InputError(
                    f"unknown strategy {s!r}; choose from {', '.join(STRATEGY_CHOICES)}, all"
                )  # noqa: E501
        check_bin_options(self.scenario, self.scene, self.camera)

    @property
    def source(self) -> ObjectSource:
        return ObjectSource(self.objects, self.urdfs, self.urdf_names)

    @property
    def sim_config(self) -> SimConfig:
        return SimConfig(
            camera=replace(self.camera, noise=self.noise), scene=self.scene,
            max_consecutive_failures=self.max_consecutive_failures,
        )  # fmt: skip

    def to_dict(self) -> dict:
        d = asdict(self)
        d["strategies"] = list(self.strategies)
        d["urdfs"] = len(self.urdfs)
        for name in ("urdf_names", "scene", "camera"):
            del d[name]  # follow from the URDFs; in "sim"
        d["sim"] = self.sim_config.to_dict()
        from .. import __version__
        from .protocol import detector_config

        d["settings"] = [list(kv) for kv in self.settings]
        d["detector"] = {s: detector_config(s, self.settings).to_dict() for s in self.strategies}
        d["skelgrasp_version"] = __version__
        return d


def task_name(round_index: int, strategy: str) -> str:
    return f"r{round_index:04d}_{strategy}"


def run_task(spec: BenchSpec, round_index: int, strategy: str) -> dict:
    """One (round, strategy), as the JSON-ready dict written to rounds/ (pictures as hex)."""
    from .protocol import detector_config, run_round

    k = spec.objects_per_round
    res = run_round(
        spec.scenario, spec.source, strategy, round_index, seed=spec.seed, k=k,
        cfg=spec.sim_config, max_pictures=spec.max_pictures_per_round,
        detector=detector_config(strategy, spec.settings),
    )  # fmt: skip
    out = res.to_dict()
    out["pictures"] = {name: png.hex() for name, png in res.pictures.items()}
    return out


def _star(args: tuple) -> dict:
    return run_task(*args)


def pending_tasks(spec: BenchSpec, out: Path) -> list[tuple[int, str]]:
    done = {p.stem for p in (out / "rounds").glob("r*.json")}
    return [
        (r, s) for r in range(spec.rounds) for s in spec.strategies
        if task_name(r, s) not in done
    ]  # fmt: skip


def _prepare(spec: BenchSpec, out: Path, resume: bool) -> None:
    prepare_folder(out, spec.to_dict(), resume, ("rounds", "failures"))


def prepare_folder(out: Path, config: dict, resume: bool, folders: tuple[str, ...]) -> None:
    """Start or resume a run in ``out``: ``config.json`` holds ``config``, and ``--resume``
    refuses a folder started with another; makes ``folders`` and removes the temporary
    files a killed run left."""
    config_path = out / "config.json"
    wanted = json.loads(json.dumps(config))
    if config_path.exists():
        if not resume:
            raise InputError(f"{str(out)!r} already holds a run; pass --resume or another --out")
        refuse_other_settings(out, json.loads(config_path.read_text()), wanted)
    for name in folders:
        (out / name).mkdir(parents=True, exist_ok=True)
    for folder in (out, *(out / name for name in folders)):
        for stale in folder.glob(".*.tmp"):  # a write a kill interrupted: never renamed
            stale.unlink()
    if not config_path.exists():
        write_atomic(config_path, json.dumps(wanted, indent=1, sort_keys=True))


def _execute(
    spec: BenchSpec, tasks: list[tuple[int, str]], workers: int, ray_address: str | None
) -> Iterator[dict]:
    if ray_address is not None:
        yield from _execute_ray(spec, tasks, ray_address)
    else:
        yield from map_unordered(_star, [(spec, r, s) for r, s in tasks], workers)


def map_unordered(fn: Callable[[Any], Any], items: list, workers: int) -> Iterator[Any]:
    """``fn`` of every item, in this process (``workers`` <= 1, in order) or in
    ``workers`` spawned processes (in the order they finish). ``fn`` must be a module-level
    function and the items picklable."""
    if workers <= 1:
        for item in items:
            yield fn(item)
        return
    import multiprocessing as mp

    with mp.get_context("spawn").Pool(workers) as pool:
        yield from pool.imap_unordered(fn, items)


def _execute_ray(spec: BenchSpec, tasks: list[tuple[int, str]], address: str) -> Iterator[dict]:
    try:
        import ray
    except ImportError:
        raise InputError("--ray needs Ray: pip install 'skelgrasp[ray]'") from None
    if not ray.is_initialized():
        ray.init(address=address, log_to_driver=False)
    remote = ray.remote(run_task)
    pending = [remote.remote(spec, r, s) for r, s in tasks]
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        yield ray.get(done[0])


def progress_bar(total: int, initial: int, unit: str = "round") -> object:
    """A tqdm bar on stderr, or None without tqdm."""
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is part of the [sim] extra
        return None
    return tqdm(total=total, initial=initial, unit=unit, file=sys.stderr, dynamic_ncols=True)


def run_benchmark(
    spec: BenchSpec,
    out: str | Path,
    *,
    workers: int = 1,
    ray_address: str | None = None,
    resume: bool = False,
    progress: bool = True,
) -> dict:
    """Run every pending task of ``spec`` into ``out`` and write the results; return
    ``results.json``'s document plus ``"run"`` (attempts, wall seconds, attempts per minute
    of this invocation)."""
    out = Path(out)
    _prepare(spec, out, resume)
    tasks = pending_tasks(spec, out)
    total = spec.rounds * len(spec.strategies)
    bar = progress_bar(total, total - len(tasks)) if progress else None
    start = time.perf_counter()
    attempts = 0
    for result in _execute(spec, tasks, workers, ray_address):
        for name, png in result.pop("pictures", {}).items():
            write_atomic(out / "failures" / name, bytes.fromhex(png))
        name = task_name(result["round"], result["strategy"])
        write_atomic(out / "rounds" / f"{name}.json", json.dumps(result, sort_keys=True))
        attempts += len(result["attempts"])
        if bar is not None:
            bar.update(1)  # type: ignore[attr-defined]
            wall = time.perf_counter() - start
            bar.set_postfix(attempts_per_min=f"{attempts / max(wall, 1e-9) * 60:.1f}")  # type: ignore[attr-defined]  # noqa: E501
    if bar is not None:
        bar.close()  # type: ignore[attr-defined]
    wall = time.perf_counter() - start
    from .report import write_report

    doc = write_report(spec, out, load_rounds(out, spec))
    doc["run"] = {
        "attempts": attempts,
        "wall_s": round(wall, 2),
        "attempts_per_min": round(attempts / wall * 60, 2) if wall > 0 and attempts else 0.0,
    }
    return doc


def load_rounds(out: Path, spec: BenchSpec) -> list[RoundResult]:
    results = []
    for r in range(spec.rounds):
        for s in spec.strategies:
            path = out / "rounds" / f"{task_name(r, s)}.json"
            if path.exists():
                results.append(RoundResult.from_dict(json.loads(path.read_text())))
    return results
