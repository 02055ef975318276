"""The Dockerfile read as its instructions (no docker here): what tests/deploy holds it to."""
from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class Instruction:
    stage: str  # the stage's name (FROM ... AS name)
    keyword: str  # upper case: FROM, RUN, COPY, ...
    text: str  # the arguments, continuation lines joined


def instructions(path: Path = ROOT / "Dockerfile") -> list[Instruction]:
    found, stage, pending = [], "", ""
    for line in path.read_text().splitlines():
        if not pending and (not line.strip() or line.lstrip().startswith("#")):
            continue
        if line.rstrip().endswith("\\"):
            pending += line.rstrip()[:-1] + " "
            continue
        keyword, _, text = (pending + line).strip().partition(" ")
        pending = ""
        keyword = keyword.upper()
        if keyword == "FROM":
            stage = re.split(r"\s+[Aa][Ss]\s+", text)[-1].strip() if re.search(r"\s[Aa][Ss]\s", text) else text
        found.append(Instruction(stage, keyword, " ".join(text.split())))
    return found


def stage_chain(steps: list[Instruction], stage: str) -> list[Instruction]:
    """The instructions that build ``stage``: its own and its FROM parents', in build order."""
    froms = {s.stage: s.text.split()[0] for s in steps if s.keyword == "FROM"}
    chain = [stage]
    while froms.get(chain[0]) in froms:
        chain.insert(0, froms[chain[0]])
    return [s for s in steps if s.stage in chain]


def copied_sources(steps: list[Instruction]) -> list[str]:
    """The build-context paths the COPY instructions copy, in order."""
    sources = []
    for step in steps:
        if step.keyword == "COPY":
            parts = [p for p in step.text.split() if not p.startswith("--")]
            sources += [p.rstrip("/") for p in parts[:-1]]
    return sources


def arg_default(steps: list[Instruction], name: str) -> str | None:
    for step in steps:
        if step.keyword == "ARG" and step.text.partition("=")[0] == name:
            return step.text.partition("=")[2]
    return None


def pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def wheel_sources() -> set[str]:
    """What building the wheel reads: pyproject.toml, its readme, crossview/ and the folders
    pyproject.toml's package-dir maps into the crossview package."""
    project = pyproject()
    return {"pyproject.toml", project["project"]["readme"], "crossview",
            *project["tool"]["setuptools"]["package-dir"].values()}
