"""A campaign's results: one Parquet file, a row per run, that a killed campaign does not lose.

Parquet cannot be appended to in place, and a file being written has no footer until it is closed,
so every finished row first goes to a journal beside the file (``FILE.parquet.journal``, one JSON
line per row, flushed as it comes); the Parquet file itself is rewritten whole, atomically (a
temporary file renamed over it), every :data:`CHECKPOINT_S` seconds and at the end, when the
journal is removed. ``--resume`` reads both, so a killed campaign loses at most its runs in flight.
The file's metadata holds the campaign's id (:func:`hil_bench.sweep.spec.campaign_id`): resuming
a file of another campaign is refused.
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any, Iterable

from dbc.config import ConfigError

__all__ = ["ResultStore", "check_target", "read_rows", "CHECKPOINT_S", "LEADING", "TRAILING", "RERUN_STATUSES"]

CHECKPOINT_S = 10.0
#: columns first and last in every file; between them the parameters, then the launch's figures
LEADING = ("run_key", "scenario", "mode", "controller", "secoc", "sample", "status", "seed", "sample_seed", "run_seed")
TRAILING = ("error", "wall_time_s")
#: rows that ``--resume`` runs again: their worker died, the run itself said nothing
RERUN_STATUSES = ("worker_lost",)
_META_KEY = b"hil_sweep.campaign"


def _columns(rows: Iterable[dict]) -> list[str]:
    seen: dict[str, None] = {}
    for r in rows:
        seen.update(dict.fromkeys(r))
    params = [c for c in seen if c.startswith("param.")]
    rest = [c for c in seen if c not in LEADING and c not in TRAILING and c not in params]
    return [c for c in LEADING if c in seen] + params + rest + [c for c in TRAILING if c in seen]


def read_rows(path: str | Path) -> tuple[list[dict], str | None]:
    """The rows of a campaign's Parquet file and the campaign id in its metadata."""
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    meta = table.schema.metadata or {}
    campaign = meta.get(_META_KEY)
    return table.to_pylist(), campaign.decode() if campaign else None


def _journal(path: Path) -> Path:
    return path.with_name(path.name + ".journal")


def check_target(path: str | Path, resume: bool = False, overwrite: bool = False) -> bool:
    """Whether a campaign's file (or its journal) exists.

    :raises ConfigError: it exists and neither ``resume`` nor ``overwrite`` is given.
    """
    path = Path(path)
    exists = path.exists() or _journal(path).exists()
    if exists and not (resume or overwrite):
        raise ConfigError(f"{path}: exists (pass --resume to continue its campaign, --overwrite to replace it)")
    return exists


class ResultStore:
    """The rows of one campaign, kept on disk as they come.

    :param path: the Parquet file.
    :param campaign: the campaign's id.
    :param resume: keep the rows already in ``path`` (and its journal); else start a new file.
    :param overwrite: without ``resume``, replace an existing file; else refuse to.
    :raises ConfigError: the file exists and neither is given; or it holds another campaign.
    """

    def __init__(self, path: str | Path, campaign: str, resume: bool = False, overwrite: bool = False) -> None:
        import pyarrow  # noqa: F401  (the caller checked it is installed; fail here, not at the end)

        self.path = Path(path)
        self.journal = _journal(self.path)
        self.campaign = campaign
        self.rows: dict[str, dict] = {}
        exists = check_target(self.path, resume, overwrite)
        if resume and exists:
            self._load()
        else:
            self.journal.unlink(missing_ok=True)
        self._journal = self.journal.open("a", encoding="utf-8")
        if self._journal.tell() == 0:
            self._journal.write(json.dumps({"campaign": campaign}) + "\n")
            self._journal.flush()
        self._written = time.monotonic()

    def _load(self) -> None:
        if self.path.exists():
            rows, campaign = read_rows(self.path)
            self._check(campaign, self.path)
            self.rows.update((r["run_key"], r) for r in rows)
        if self.journal.exists():
            lines = self.journal.read_text(encoding="utf-8").splitlines()
            if lines:
                self._check(json.loads(lines[0]).get("campaign"), self.journal)
            for line in lines[1:]:
                try:
                    r = json.loads(line)
                except json.JSONDecodeError:  # the last line of a killed campaign, half written
                    continue
                self.rows[r["run_key"]] = r
        self.rows = {k: r for k, r in self.rows.items() if r.get("status") not in RERUN_STATUSES}

    def _check(self, campaign: str | None, where: Path) -> None:
        if campaign != self.campaign:
            raise ConfigError(f"{where}: holds the rows of campaign {campaign}, not of this one ({self.campaign}: "
                              "another spec or other parameter files); use another --out, or --overwrite")

    def __contains__(self, key: str) -> bool:
        return key in self.rows

    def add(self, row: dict[str, Any]) -> None:
        """Keep a finished row: in the journal at once, in the Parquet file at the next checkpoint."""
        self.rows[row["run_key"]] = row
        self._journal.write(json.dumps(row) + "\n")
        self._journal.flush()
        if time.monotonic() - self._written > CHECKPOINT_S:
            self.write()

    def ordered(self, order: list[str] | None = None) -> list[dict[str, Any]]:
        """Every row, in ``order`` of run keys (the others after them, in the order they came)."""
        rank = {k: i for i, k in enumerate(order or ())}
        return sorted(self.rows.values(), key=lambda r: rank.get(r["run_key"], len(rank)))

    def write(self, order: list[str] | None = None) -> None:
        """Rewrite the Parquet file atomically with every row, in :meth:`ordered` ``order``."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        rows = self.ordered(order)
        cols = _columns(rows)
        table = pa.Table.from_pylist([{c: r.get(c) for c in cols} for r in rows])
        table = table.replace_schema_metadata({_META_KEY: self.campaign.encode()})
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, self.path)
        self._written = time.monotonic()

    def close(self, order: list[str] | None = None) -> None:
        """Write the final file and remove the journal."""
        self.write(order)
        self._journal.close()
        self.journal.unlink(missing_ok=True)
