"""Drift check between the stage registry and `dvc.yaml` / `params.yaml`.

For every registered stage, dvc.yaml must hold a stage of the same name whose command, data and code
dependencies, params and outputs are the ones the declaration implies:

- per-sequence stages (`foreach: ${sequences}`): `octo <command> data/${item} --params params.yaml`, deps
  `data/${item}/<source>` for each source plus the stage's package, `schemas` and `pipeline` (and its
  `code_deps`), params `[<name>]`, outs `[data/${item}/<output>]`;
- simulated-sequence stages (`foreach: ${simulate}`): `octo <command> --params params.yaml --params-section
  <name>.${key} --out data/${key}/<output>`, params `[<name>.${key}]`, outs `[data/${key}/<output>]`;
- stages over all sequences, once per entry of a params list (`foreach: ${<name>.modalities}` or
  `${<name>.variants}`): `octo <command> data --modality ${item} --params params.yaml` (`--variant`), deps
  `data/<sequence>/<source>` for each sequence of the section's `sequences` and `held_out_sequences` (listed: DVC
  cannot loop inside a stage) plus the code, params `[<name>]`, outs `[data/<output>/${item}]`;
- a `shared` input of a per-sequence stage is the dependency `data/<source>[/<subpath>]` (the same for every
  sequence).

dvc.yaml may hold no stage the registry does not know, and params.yaml must hold every stage's section in a
form its params dataclass accepts. `drift(...)` returns one line per difference (empty: in sync).

dvc.yaml is generated (`render_dvc_yaml`, written by `octo dvc-yaml`), never edited by hand. DVC's templating
loops a stage over a list (`foreach`), but cannot expand a list inside a stage's deps ("Cannot interpolate data
of type list"), so a stage over all sequences must list each sequence's input itself: those lines follow
params.yaml only by regenerating the file. The per-sequence stages stay `foreach` templates, so adding a sequence
changes only the cross-sequence stages' deps; `octo <stage>` run by DVC (DVC_ROOT set) refuses to start while
dvc.yaml and params.yaml disagree (`app.cli`).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml

from pipeline.config import read_yaml
from pipeline.errors import ConfigError
from pipeline.stage_contract import ACROSS, SEQUENCE_LISTS, Stage


def expected_dvc_stage(stage: Stage, params_doc: Mapping[str, Any] | None = None,
                       code_root: str = "") -> dict[str, Any]:
    """The dvc.yaml entry `stage` implies (see the module docstring); `params_doc` (params.yaml) is needed by
    per-modality stages, whose dependencies list the sequences of their section; `code_root` is the path from
    the dvc.yaml's folder to the repository root ("" at the root, "../../" for a training set's)."""
    code = [f"{code_root}{c}" for c in (f"stages/{stage.name}", *stage.code_deps, "schemas", "pipeline")]
    shared = list(dict.fromkeys(f"data/{i.source}/{i.subpath}".rstrip("/") for i in stage.inputs
                                if i.shared and i.source is not None))
    if stage.foreach in ACROSS:
        section = (params_doc or {}).get(stage.name) or {}
        sequences = list(dict.fromkeys(q for key in SEQUENCE_LISTS for q in (section.get(key) or [])))
        return {
            "foreach": f"${{{stage.name}.{stage.foreach}}}",
            "do": {
                "cmd": f"octo {stage.command} data --{ACROSS[stage.foreach]} ${{item}} --params params.yaml",
                "deps": [f"data/{q}/{s}" for q in sequences for s in stage.sources] + shared + code,
                "params": [stage.name],
                "outs": [f"data/{stage.output}/${{item}}"],
            },
        }
    if stage.foreach == "simulate":
        return {
            "foreach": "${simulate}",
            "do": {
                "cmd": f"octo {stage.command} --params params.yaml --params-section {stage.name}.${{key}} "
                       f"--out data/${{key}}/{stage.output}",
                "deps": code,
                "params": [f"{stage.name}.${{key}}"],
                "outs": [f"data/${{key}}/{stage.output}"],
            },
        }
    return {
        "foreach": "${sequences}",
        "do": {
            "cmd": f"octo {stage.command} data/${{item}} --params params.yaml",
            "deps": [f"data/${{item}}/{s}" for s in stage.sources] + shared + code,
            "params": [stage.name],
            "outs": [f"data/${{item}}/{stage.output}"],
        },
    }


def _params_drift(stage: Stage, params_doc: Mapping[str, Any], params_path: Path) -> list[str]:
    if stage.foreach == "simulate":
        entries = params_doc.get(stage.name) or {}
        sections = [(f"{stage.name}.{k}", v) for k, v in entries.items()] if isinstance(entries, Mapping) else []
        if not sections:
            return [f"{params_path}: no `{stage.name}` entries (each simulated sequence is one)"]
    else:
        if stage.name not in params_doc:
            return [f"{params_path}: no `{stage.name}` section (dvc.yaml lists it as the stage's params)"]
        sections = [(stage.name, params_doc[stage.name] or {})]
    problems = []
    for key, section in sections:
        try:
            stage.params_from(section, f"{params_path}: section {key!r}")
        except ConfigError as err:
            problems.append(str(err))
    return problems


def drift(stages: Iterable[Stage], dvc_yaml: Path, params_yaml: Path, code_root: str = "") -> list[str]:
    """Differences between the registry and dvc.yaml / params.yaml, one line each (empty when in sync)."""
    dvc_stages = read_yaml(dvc_yaml).get("stages") or {}
    params_doc = read_yaml(params_yaml)
    problems: list[str] = []
    registered = list(stages)
    for stage in registered:
        if stage.name not in dvc_stages:
            problems.append(f"{dvc_yaml}: no stage {stage.name!r} (the registry has it)")
            continue
        want, have = expected_dvc_stage(stage, params_doc, code_root), dvc_stages[stage.name]
        if have.get("foreach") != want["foreach"]:
            problems.append(f"{dvc_yaml}: {stage.name}.foreach is {have.get('foreach')!r}, want {want['foreach']!r}")
        body = have.get("do") or {}
        for key, value in want["do"].items():
            got = " ".join(str(body.get(key, "")).split()) if key == "cmd" else body.get(key)
            if got != value:
                problems.append(f"{dvc_yaml}: {stage.name}.do.{key} is {got!r}, the registry implies {value!r}")
        problems += _params_drift(stage, params_doc, params_yaml)
    known = {s.name for s in registered}
    problems += [f"{dvc_yaml}: stage {name!r} is not in the registry (app/registry.py)"
                 for name in dvc_stages if name not in known]
    return problems


DVC_YAML_HEADER = """\
# Generated by `octo dvc-yaml` from the stage registry (app/registry.py) and params.yaml: do not edit by hand.
# After changing `sequences` (or a cross-sequence stage's `sequences`) in params.yaml, run `octo dvc-yaml` again;
# `octo` refuses to run a stage under `dvc repro` while this file and params.yaml disagree (pipeline/dvc_check.py).
"""


class _IndentedLists(yaml.SafeDumper):
    """Block lists indented under their key, as people write them."""

    def increase_indent(self, flow: bool = False, indentless: bool = False) -> None:
        super().increase_indent(flow, False)


def render_dvc_yaml(stages: Iterable[Stage], params_doc: Mapping[str, Any], code_root: str = "") -> str:
    """The text of dvc.yaml for `stages` (in order) and params.yaml's content `params_doc`: one block per
    stage, a blank line between them."""
    def dump(doc: Mapping[str, Any]) -> str:
        return yaml.dump(doc, Dumper=_IndentedLists, sort_keys=False, width=120, default_flow_style=False)

    blocks = [dump({"vars": ["params.yaml"]}), "stages:\n"]
    for stage in stages:
        entry = dump({stage.name: expected_dvc_stage(stage, params_doc, code_root)})
        blocks.append("".join(f"  {line}\n" for line in entry.splitlines()) + "\n")
    return DVC_YAML_HEADER + "\n" + "".join(blocks).rstrip("\n") + "\n"
