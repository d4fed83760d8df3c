"""The `octo` command line: `info`, `batch`, and one sub-command per registered stage, derived from the registry.

Every stage command has the same shape (`pipeline.stage_contract`):

    octo <stage> [SEQUENCE_DIR] [--<input> PATH ...] [--<param> VALUE ...] [--params params.yaml] [--out DIR]

`SEQUENCE_DIR` (per-sequence stages) fills every input from the DVC layout (`SEQUENCE_DIR/<source>/<subpath>`)
and `--out` with `SEQUENCE_DIR/<output>`; explicit options win. Per-modality stages over all sequences
(`foreach: modalities`, e.g. `octo train-tokenizer data --modality rgb`) take `DATA_DIR` instead: their input is
that folder and `--out` defaults to `DATA_DIR/<output>/<modality>`. Parameters: the dataclass defaults, then the
stage's section of `--params` (strictly: unknown keys are errors), then the options given on the command line.

Project errors (`OctoError`) are printed as one clear message and exit with status 2, never a traceback.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import sys
import types
import typing
from pathlib import Path
from typing import Any, Literal, get_args, get_origin, get_type_hints

import click

from app.batch import run_batch
from app.info import print_bag_info
from app.registry import STAGES, per_sequence_stages
from pipeline.config import read_yaml
from pipeline.errors import ConfigError, OctoError
from pipeline.stage_contract import Stage, cli_option
from pipeline.training_sets import generated_files, stale_files


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.option("-v", "--verbose", count=True, help="More log output (-v info, -vv debug).")
def octo(verbose: int) -> None:
    """OctoSense offline pipeline."""
    level = logging.WARNING - 10 * min(verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")


@octo.command()
@click.argument("bag", type=click.Path(path_type=Path))
def info(bag: Path) -> None:
    """Print topics, message types, counts, rates, bytes per topic and duration of BAG; or check a released sequence.

    BAG is a rosbag2 directory (mcap or sqlite3), a .mcap file, a ROS 1 .bag file or an Ouster .pcap; or a released
    OctoSense sequence (a directory with data.h5 / events.h5), checked against schemas/release_schema.yaml (exit 1
    when it does not match).
    """
    if bag.is_dir() and any((bag / name).exists() for name in ("data.h5", "events.h5")):
        sys.exit(_print_release_check(bag))
    sys.exit(print_bag_info(bag))


def _print_release_check(directory: Path) -> int:
    from pipeline.release_schema import validate_release

    problems = validate_release(directory)
    for name, found in problems.items():
        click.echo(f"{name}: {'ok' if not found else f'{len(found)} problems'}")
        for line in found:
            click.echo(f"  {line}")
    return 1 if any(problems.values()) else 0


def _unwrap_optional(tp: Any) -> Any:
    if get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        return args[0] if len(args) == 1 else tp
    return tp


def _param_option(f: dataclasses.Field, tp: Any) -> click.Option | None:
    """A CLI option for a scalar params field (None for fields that only params.yaml can set)."""
    tp = _unwrap_optional(tp)
    doc = f"params field `{f.name}` (overrides --params)"
    name = cli_option(f)
    if tp is bool:
        negative = "--no-" + name.removeprefix("--")
        return click.Option([f"{name}/{negative}", f.name], default=None, help=doc)
    if get_origin(tp) is Literal:
        return click.Option([name, f.name], type=click.Choice([str(a) for a in get_args(tp)]), default=None, help=doc)
    if tp in (int, float, str):
        return click.Option([name, f.name], type=tp, default=None, help=doc)
    if tp is Path:
        return click.Option([name, f.name], type=click.Path(path_type=Path), default=None, help=doc)
    return None


def _stage_command(stage: Stage) -> click.Command:
    """The click command of a stage, built from its declaration."""
    hints = get_type_hints(stage.params_type)
    options: list[click.Parameter] = []
    if stage.foreach != "simulate":
        options.append(click.Argument(["sequence_dir"], required=False, type=click.Path(path_type=Path)))
    input_names = [i.name for i in stage.inputs]
    for spec in stage.inputs:
        options.append(click.Option([spec.option, spec.name], type=click.Path(path_type=Path), default=None,
                                    help=spec.help + ("" if spec.required else " (optional)")))
    param_fields = []
    for f in stage.cli_fields():
        opt = _param_option(f, hints[f.name])
        if opt is not None:
            options.append(opt)
            param_fields.append(f.name)
    options.append(click.Option(["--params", "params_path"], type=click.Path(path_type=Path), default=None,
                                help=f"params.yaml whose `{stage.name}` section sets the parameters."))
    options.append(click.Option(["--params-section", "params_section"], default=None,
                                help=f"The params.yaml section to read (default: {stage.name})."))
    options.append(click.Option(["--out"], type=click.Path(path_type=Path), default=None,
                                help=f"Output directory (replaced; default: SEQUENCE_DIR/{stage.output})."))

    def callback(**kwargs: Any) -> None:
        _refuse_a_stale_dag()
        sequence_dir: Path | None = kwargs.get("sequence_dir")
        across = stage.across_field is not None
        inputs: dict[str, Path | None] = {}
        if sequence_dir is not None:
            inputs = {i.name: sequence_dir for i in stage.inputs} if across else stage.sequence_inputs(sequence_dir)
        inputs |= {n: kwargs[n] for n in input_names if kwargs[n] is not None}
        inputs = {i.name: inputs.get(i.name) for i in stage.inputs}
        overrides = {n: kwargs[n] for n in param_fields}
        params = stage.load_params(kwargs["params_path"], overrides, kwargs["params_section"])
        out = kwargs["out"]
        if out is None and sequence_dir is not None:
            out = (sequence_dir / stage.output / getattr(params, str(stage.across_field)) if across
                   else sequence_dir / stage.output)
        if out is None:
            where = "DATA_DIR" if across else "SEQUENCE_DIR"
            raise click.UsageError(f"octo {stage.command}: give --out DIR (or a {where})")
        stage.check_inputs(inputs)
        status = stage.run(params, inputs, Path(out))
        click.echo(f"octo {stage.command}: wrote {out}" + (f" (exit {status})" if status else ""))
        sys.exit(status)

    return click.Command(stage.command, params=options, callback=callback, help=stage.summary)


def _refuse_a_stale_dag() -> None:
    """Under `dvc repro` (DVC sets DVC_ROOT), stop before any work when the project's generated DVC files (the root
    dvc.yaml, each training set's params.yaml and dvc.yaml) no longer follow its params.yaml: DVC would run the
    cross-sequence stages without the new sequences' inputs, or fail on removed ones (`pipeline.dvc_check`)."""
    root = os.environ.get("DVC_ROOT")
    if not root or not (Path(root) / "params.yaml").is_file():
        return
    stale = stale_files(generated_files(STAGES.values(), Path(root), read_yaml(Path(root) / "params.yaml")))
    if stale:
        raise ConfigError(f"{', '.join(map(str, stale))}: not what {Path(root) / 'params.yaml'} and the stage "
                          f"registry generate; run `octo dvc-yaml` in {root}, then `dvc repro` again")


for _stage in STAGES.values():
    octo.add_command(_stage_command(_stage))


@octo.command("dvc-yaml")
@click.option("--root", "root", type=click.Path(path_type=Path), default=Path("."), show_default=True,
              help="The project folder holding params.yaml (the files are written there and under sets/).")
@click.option("--check", is_flag=True, help="Write nothing; list the files that differ and exit 1 when any does.")
def dvc_yaml(root: Path, check: bool) -> None:
    """Write dvc.yaml, and each training set's sets/<name>/{params,dvc}.yaml, from the stage registry and
    params.yaml (run it after changing the sequences or the sets)."""
    files = generated_files(STAGES.values(), root, read_yaml(root / "params.yaml"))
    stale = stale_files(files)
    if check:
        for path in stale:
            click.echo(f"{path}: differs from what `octo dvc-yaml` writes")
        sys.exit(1 if stale else 0)
    for path in stale:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(files[path])
        tmp.replace(path)
        click.echo(f"octo dvc-yaml: wrote {path}")
    if not stale:
        click.echo(f"octo dvc-yaml: {len(files)} files up to date")


@octo.command()
@click.argument("stage", type=click.Choice([s.command for s in per_sequence_stages()]))
@click.option("--params", "params_path", type=click.Path(path_type=Path), default=Path("params.yaml"),
              show_default=True, help="params.yaml listing the sequences and each stage's parameters.")
@click.option("--data", "data_dir", type=click.Path(path_type=Path), default=Path("data"), show_default=True,
              help="Folder holding one directory per sequence (<sequence>/raw holds bag/ and rig/).")
@click.option("--scheduler", envvar="DASK_SCHEDULER_ADDRESS", default=None,
              help="dask scheduler address (default: $DASK_SCHEDULER_ADDRESS, else a local cluster).")
def batch(stage: str, params_path: Path, data_dir: Path, scheduler: str | None) -> None:
    """Run STAGE for every sequence of params.yaml in parallel on dask (same code and layout as dvc repro)."""
    chosen = next(s for s in per_sequence_stages() if s.command == stage)
    results = run_batch(chosen, params_path, data_dir, scheduler)
    failed = 0
    for r in results:
        status = f"error: {r.error}" if r.error else f"exit {r.value}"
        failed += bool(r.error) or r.value != 0
        click.echo(f"{r.item.sequence_dir.name}: {status}")
    sys.exit(1 if failed else 0)


def main() -> None:
    """Console entry point."""
    try:
        octo.main(standalone_mode=False)
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)
    except click.ClickException as exc:
        exc.show()
        sys.exit(exc.exit_code)
    except click.exceptions.Abort:
        click.echo("aborted", err=True)
        sys.exit(130)
    except OctoError as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(2)
