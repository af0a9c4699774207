"""The ledger of a long fuzz run: a folder that lets a run stop and resume, and several processes
share it (each shard appends to its own file), and that the summary reads back.

    STATE/run.json             the run's settings (seed, timeout, memory, cli_every, real
                               seeds) and the command that started it
    STATE/results-K-of-N.jsonl one line per case: kind, case, class, what, detail, seconds

A resumed run must use the same settings (else the cases would not be the same); a torn last
line (the process killed mid-write) is ignored and that case runs again.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from .harness import Report
from .kinds import Outcome


class SettingsDiffer(Exception):
    """The ledger was started with other settings."""


class Ledger:
    def __init__(self, folder: str | os.PathLike, settings: dict, shard: tuple[int, int]):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self._claim_settings(settings)
        self._own = self.folder / f"results-{shard[0]}-of-{shard[1]}.jsonl"
        _cut_torn_tail(self._own)
        self._done = {(r["kind"], r["case"]) for r in read_results(self.folder)}
        self._mine = list(_lines(self._own)) if self._own.exists() else []
        self._file = open(self._own, "a", encoding="utf-8")

    def _claim_settings(self, settings: dict) -> None:
        path = self.folder / "run.json"
        if path.exists():
            old = json.loads(path.read_text())
            if _cases_made_by(old) != _cases_made_by(settings):
                raise SettingsDiffer(f"{path}: started with {old}, not {settings}")
            return
        tmp = path.with_name(f".run.json.tmp-{os.getpid()}")
        tmp.write_text(json.dumps(settings, indent=1))
        os.replace(tmp, path)

    def done(self, kind: str, case: int) -> bool:
        return (kind, case) in self._done

    def record(self, kind: str, case: int, what: str, outcome: Outcome, seconds: float) -> None:
        line = {"kind": kind, "case": case, "class": outcome.kind, "what": what,
                "detail": outcome.detail, "seconds": round(seconds, 3)}
        self._file.write(json.dumps(line) + "\n")
        self._file.flush()
        self._done.add((kind, case))

    def report(self) -> Report:
        """This shard's results so far (what a resumed process goes on from)."""
        return report_of(self._mine)

    def close(self) -> None:
        self._file.close()


def _cut_torn_tail(path: Path) -> None:
    """Drop a last line without its newline (the process killed mid-write), so the next record
    starts a line of its own."""
    if not path.exists():
        return
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        with open(path, "r+b") as f:
            f.truncate(data.rfind(b"\n") + 1)


def _cases_made_by(settings: dict) -> dict:
    """The settings that decide the cases and their outcomes (not the command that wrote them:
    a resumed run may ask for more cases)."""
    return {k: v for k, v in settings.items() if k != "command"}


def _lines(path: Path):
    with open(path, encoding="utf-8") as f:
        for line in f:
            try:
                yield json.loads(line)
            except json.JSONDecodeError:  # a torn last line: that case runs again
                continue


def read_results(folder: str | os.PathLike) -> list[dict]:
    """Every shard's results, each case once (the first record of it)."""
    seen, out = set(), []
    for path in sorted(Path(folder).glob("results-*.jsonl")):
        for r in _lines(path):
            if (r["kind"], r["case"]) not in seen:
                seen.add((r["kind"], r["case"]))
                out.append(r)
    return out


def report_of(results: list[dict]) -> Report:
    report = Report()
    for r in results:
        report.add(r["kind"], r["case"], r["what"], Outcome(r["class"], r["detail"]), r["seconds"])
    return report


def settings_of(folder: str | os.PathLike) -> dict:
    return json.loads((Path(folder) / "run.json").read_text())
