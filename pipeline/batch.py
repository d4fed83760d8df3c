"""`octo batch STAGE`: run a per-sequence stage for every sequence of params.yaml at once, on dask.

DVC runs `foreach` stages one after the other; on a cluster over hundreds of sequences this fans the same stage
code out to dask workers instead (`--scheduler ADDRESS` or `DASK_SCHEDULER_ADDRESS`, e.g. a dask-jobqueue
SLURMCluster; a LocalCluster otherwise). The directory layout is DVC's: `<data>/<sequence>/raw` (bag/, rig/),
`<data>/<sequence>/decoded`, `<data>/<sequence>/synced`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from pipeline.config import from_mapping, read_yaml, to_jsonable
from pipeline.errors import ConfigError
from pipeline.execution import TaskResult, run_per_sequence


@dataclass(frozen=True)
class SequenceJob:
    """One stage run: the stage, the sequence's directory and the clock_sync parameters (as plain data)."""

    stage: str
    sequence_dir: Path
    clock_sync_params: dict


def run_job(job: SequenceJob) -> int:
    """Run one stage on one sequence (in a dask worker); returns the stage's exit status."""
    if job.stage == "decode":
        from stages.decode.stage import run_decode

        raw = job.sequence_dir / "raw"
        return run_decode(raw / "bag", job.sequence_dir / "decoded", raw / "rig", None, False)
    from stages.clock_sync.config import ClockSyncParams
    from stages.clock_sync.stage import run_clock_sync

    params = from_mapping(ClockSyncParams, job.clock_sync_params, "clock_sync")
    return run_clock_sync(job.sequence_dir / "decoded", job.sequence_dir / "raw" / "rig",
                          job.sequence_dir / "synced", params)


def sequences_of(params_path: Path) -> list[str]:
    """The `sequences` list of params.yaml (a list of names; anything else is an error naming the file)."""
    data = read_yaml(params_path)
    seqs = data.get("sequences")
    if not isinstance(seqs, list) or not all(isinstance(s, str) for s in seqs):
        raise ConfigError(f"{params_path}: `sequences` must be a list of sequence names, got {seqs!r}")
    return seqs


def run_batch(stage: str, params_path: Path, data_dir: Path, scheduler: str | None) -> list[TaskResult]:
    """Run `stage` for every sequence in `params_path` on dask; results per sequence."""
    from stages.clock_sync.config import ClockSyncParams

    data = read_yaml(params_path)
    cs = from_mapping(ClockSyncParams, data.get("clock_sync") or {}, f"{params_path}: section 'clock_sync'")
    jobs = [SequenceJob(stage, data_dir / name, to_jsonable(cs)) for name in sequences_of(params_path)]
    return run_per_sequence(run_job, jobs, scheduler)
