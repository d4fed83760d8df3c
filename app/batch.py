"""`octo batch STAGE`: run a per-sequence stage for every sequence of params.yaml at once, on dask.

DVC runs `foreach` stages one after the other; on a cluster over hundreds of sequences this fans the same stage
code out to dask workers instead (`--scheduler ADDRESS` or `DASK_SCHEDULER_ADDRESS`, e.g. a dask-jobqueue
SLURMCluster; a LocalCluster otherwise). The directory layout is DVC's: `<data>/<sequence>/<output>` per stage,
inputs where the stage declares them (`pipeline.stage_contract.StageInput`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipeline.config import read_yaml
from pipeline.errors import ConfigError
from pipeline.execution import TaskResult, run_per_sequence
from pipeline.stage_contract import Stage


@dataclass(frozen=True)
class SequenceJob:
    """One stage run: the stage's name, the sequence's directory and the stage's parameters."""

    stage: str
    sequence_dir: Path
    params: Any


def run_job(job: SequenceJob) -> int:
    """Run one stage on one sequence (in a dask worker); returns the stage's exit status."""
    from app.registry import STAGES

    stage = STAGES[job.stage]
    inputs = stage.sequence_inputs(job.sequence_dir)
    stage.check_inputs(inputs)
    return stage.run(job.params, inputs, job.sequence_dir / stage.output)


def sequences_of(params_path: Path) -> list[str]:
    """The `sequences` list of params.yaml (a list of names; anything else is an error naming the file)."""
    seqs = read_yaml(params_path).get("sequences")
    if not isinstance(seqs, list) or not all(isinstance(s, str) for s in seqs):
        raise ConfigError(f"{params_path}: `sequences` must be a list of sequence names, got {seqs!r}")
    return seqs


def run_batch(stage: Stage, params_path: Path, data_dir: Path, scheduler: str | None) -> list[TaskResult]:
    """Run `stage` for every sequence in `params_path` on dask; results per sequence."""
    params = stage.load_params(params_path)
    jobs = [SequenceJob(stage.name, data_dir / name, params) for name in sequences_of(params_path)]
    return run_per_sequence(run_job, jobs, scheduler)
