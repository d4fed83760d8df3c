"""The stage contract: what every stage declares once, and what the composition root derives from it.

A stage is a package under `stages/` whose `__init__.py` holds one `Stage`:

- `name`: snake_case; the DVC stage name, the `params.yaml` section and the registry key (the CLI command is
  the name with dashes, `clock_sync` -> `octo clock-sync`);
- `params_type`: a frozen dataclass loaded strictly from that section (`pipeline.config`); every tunable of
  the stage is a field. Scalar fields are also CLI options (`--<field>`, or the field's `metadata["cli"]`);
- `inputs`: where each input lies in a sequence directory (`data/<sequence>/<source>/<subpath>`) and which
  stage writes it (`source` is the upstream stage's `output`; `raw` is the recording, simulated or copied);
- `output`: the directory it writes in a sequence directory (`decoded`, `synced`, ...);
- `run(params, inputs, out) -> exit code`, imported lazily (`lazy_run`), so that the CLI starts fast;
- `foreach`: what DVC runs it over: `sequences` (once per sequence of params.yaml, the default), `simulate` (once
  per simulated sequence), or a list of its params (`ACROSS`: `modalities`, `variants`): once per entry, over the
  outputs of all the sequences its params list (`sequences`, and `held_out_sequences` where it has them), e.g.
  one tokenizer per modality from every sequence's windows. Such a stage's params have the list field, its
  singular (`modality`, `variant`: the entry to run) and `sequences`; its one input is the data folder that holds
  `<sequence>/<source>` for each sequence; its output is `data/<output>/<entry>`.
- an input may be `shared`: written once for all sequences beside them (`data/<source>`, e.g. the tokenizers a
  per-sequence stage applies), not inside each sequence directory.

The CLI commands (`app.cli`), `octo batch`'s choices (`app.batch`) and the `dvc.yaml` drift check
(`pipeline.dvc_check`) are all derived from these declarations.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from pipeline.config import from_mapping, read_yaml
from pipeline.errors import ConfigError

StageInputs = Mapping[str, Path | None]
RunFn = Callable[[Any, StageInputs, Path], int]
Foreach = Literal["sequences", "simulate", "modalities", "variants"]
ACROSS: dict[str, str] = {"modalities": "modality", "variants": "variant"}  # list of entries -> the entry's field
SEQUENCE_LISTS = ("sequences", "held_out_sequences")  # the params fields naming the sequences an ACROSS stage reads


@dataclass(frozen=True)
class StageInput:
    """One input of a stage: the CLI option `--<name>` and the key of `inputs` given to `run`.

    source: the sequence sub-directory it lies in, i.e. the `output` of the stage that writes it (`raw` for the
        recording itself); None for an input that is only an option (e.g. an Ouster metadata override).
    subpath: the path below `source` (`bag`, `rig`, `truth`), "" for the directory itself.
    required: a required input must exist; an optional one is passed as None when absent.
    shared: the input lies beside the sequence directories (`<data>/<source>`), written once for all of them.
    """

    name: str
    help: str
    source: str | None = None
    subpath: str = ""
    required: bool = True
    shared: bool = False

    @property
    def option(self) -> str:
        """The CLI option, e.g. ``--decoded``."""
        return "--" + self.name.replace("_", "-")

    def in_sequence(self, sequence_dir: Path) -> Path | None:
        """Where this input lies in a sequence directory (None when it is not part of the layout)."""
        if self.source is None:
            return None
        path = (sequence_dir.parent if self.shared else sequence_dir) / self.source
        return path / self.subpath if self.subpath else path


@dataclass(frozen=True)
class Stage:
    """One stage of the pipeline (see the module docstring)."""

    name: str
    summary: str
    params_type: type
    inputs: tuple[StageInput, ...]
    output: str
    run: RunFn
    foreach: Foreach = "sequences"
    code_deps: tuple[str, ...] = field(default=())

    @property
    def command(self) -> str:
        """The `octo` sub-command name."""
        return self.name.replace("_", "-")

    @property
    def sources(self) -> tuple[str, ...]:
        """The sequence sub-directories this stage reads (its DVC data dependencies), in declaration order."""
        return tuple(dict.fromkeys(i.source for i in self.inputs if i.source is not None and not i.shared))

    @property
    def shared_sources(self) -> tuple[str, ...]:
        """The data-folder directories beside the sequences this stage reads (`shared` inputs)."""
        return tuple(dict.fromkeys(i.source for i in self.inputs if i.source is not None and i.shared))

    @property
    def across_field(self) -> str | None:
        """For a stage run once per entry of a params list (`ACROSS`), the field naming the entry; else None."""
        return ACROSS.get(self.foreach)

    def sequence_inputs(self, sequence_dir: Path) -> dict[str, Path | None]:
        """Every input at its place in `sequence_dir`; an optional input that is absent there is None."""
        found: dict[str, Path | None] = {}
        for spec in self.inputs:
            path = spec.in_sequence(sequence_dir)
            found[spec.name] = path if path is not None and (spec.required or path.exists()) else None
        return found

    def check_inputs(self, inputs: StageInputs) -> None:
        """A clear error for a missing required input (naming the option and the stage that writes it)."""
        for spec in self.inputs:
            path = inputs.get(spec.name)
            if path is None and spec.required:
                raise ConfigError(f"octo {self.command}: {spec.option} is required ({spec.help})")
            if path is not None and not Path(path).exists():
                origin = f"; run the stage that writes {spec.source!r} first" if spec.source else ""
                raise ConfigError(f"octo {self.command} {spec.option} {path}: no such file or directory{origin}")

    def default_params(self) -> Any:
        """The parameters with every default (required fields make this a ConfigError naming them)."""
        return self.params_from({}, f"octo {self.command}")

    def params_from(self, section: Mapping[str, Any], where: str) -> Any:
        """Strictly build the params dataclass from a params.yaml section (`where` names it in errors)."""
        return from_mapping(self.params_type, section, where)

    def load_params(self, params_path: Path | None, overrides: Mapping[str, Any] | None = None,
                    section: str | None = None) -> Any:
        """Defaults < `section` (default: the stage name) of `params_path` < `overrides` (CLI options).

        A missing section is an error only when the params file is given and the stage has required params.
        """
        data: dict[str, Any] = {}
        where = f"octo {self.command}"
        if params_path is not None:
            doc = read_yaml(params_path)
            key = section or self.name
            value: Any = doc
            for part in key.split("."):
                value = value.get(part) if isinstance(value, Mapping) else None
            if value is not None and not isinstance(value, Mapping):
                raise ConfigError(f"{params_path}: section {key!r} must be a mapping, got {type(value).__name__}")
            data.update(value or {})
            where = f"{params_path}: section {key!r}"
        data.update({k: v for k, v in (overrides or {}).items() if v is not None})
        return self.params_from(data, where)

    def cli_fields(self) -> list[dataclasses.Field]:
        """The params fields that are CLI options: bool, int, float, str and Literal (optional or not)."""
        return [f for f in dataclasses.fields(self.params_type) if f.metadata.get("cli", True) is not False]


def cli_option(f: dataclasses.Field) -> str:
    """The CLI option of a params field: its `metadata["cli"]`, else ``--<name with dashes>``."""
    name = f.metadata.get("cli")
    return name if isinstance(name, str) else "--" + f.name.replace("_", "-")


def lazy_run(module: str, attr: str = "run") -> RunFn:
    """A `run` that imports `module` on first call (stage code pulls in numba, torch, open3d...)."""

    def run(params: Any, inputs: StageInputs, out: Path) -> int:
        fn: RunFn = getattr(importlib.import_module(module), attr)
        return fn(params, inputs, out)

    run.__qualname__ = run.__name__ = f"{module}.{attr}"
    return run
