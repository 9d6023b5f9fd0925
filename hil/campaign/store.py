"""The results store: one SQLite file per campaign, one row per run, written as runs finish.

SQLite (Python's standard library) rather than Parquet: rows arrive one at a time from any
engine, each insert is its own transaction, so a campaign killed at any moment keeps every row it
had, and ``--resume`` is a query for the seeds not yet there. ``hil.campaign compare`` and the
report read the same file; the full summary (switch records included) is kept per row as JSON
beside the columns one filters on.
"""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path
from typing import Any, Iterator, Mapping

FILENAME = "results.sqlite"
SCHEMA_VERSION = 1

_COLUMNS = (
    ("point_hash", "TEXT NOT NULL"), ("seed", "INTEGER NOT NULL"), ("family", "TEXT NOT NULL"),
    ("point", "TEXT NOT NULL"), ("tags", "TEXT NOT NULL"), ("outcome", "TEXT NOT NULL"), ("time_s", "REAL"),
    ("min_clearance_m", "REAL"), ("path_length_m", "REAL"), ("final_distance_m", "REAL"),
    ("switches", "INTEGER"), ("jumps", "INTEGER"), ("saturated_switches", "INTEGER"),
    ("worst_recovery_s", "REAL"), ("wall_s", "REAL"), ("summary", "TEXT NOT NULL"),
)


class StoreError(RuntimeError):
    """The file is not a campaign store, or belongs to a different campaign."""


def store_path(path: Path) -> Path:
    """A campaign directory or the store file itself."""
    return path / FILENAME if path.is_dir() or path.suffix != ".sqlite" else path


class ResultStore:
    def __init__(self, path: Path, create: bool = False) -> None:
        self.path = store_path(Path(path))
        if not create and not self.path.exists():
            raise StoreError(f"{self.path}: no campaign results here")
        try:
            self._db = sqlite3.connect(self.path, isolation_level=None)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)")
            cols = ", ".join(f"{n} {t}" for n, t in _COLUMNS)
            self._db.execute(f"CREATE TABLE IF NOT EXISTS runs ({cols}, PRIMARY KEY (point_hash, seed))")
        except sqlite3.DatabaseError as e:
            raise StoreError(f"{self.path}: not a campaign store ({e})") from None

    # -- the campaign's definition ----------------------------------------------------------
    def spec(self) -> dict[str, Any] | None:
        row = self._db.execute("SELECT value FROM meta WHERE key = 'spec'").fetchone()
        return json.loads(row[0]) if row else None

    def set_spec(self, spec: Mapping[str, Any]) -> None:
        self._db.execute("INSERT OR REPLACE INTO meta VALUES ('spec', ?)", (json.dumps(spec, sort_keys=True),))
        self._db.execute("INSERT OR REPLACE INTO meta VALUES ('schema', ?)", (str(SCHEMA_VERSION),))

    # -- rows -------------------------------------------------------------------------------
    def add(self, row: Mapping[str, Any]) -> None:
        sw = row["switches"]
        rec = [s["recovered_in_s"] for s in sw if s["recovered_in_s"] is not None and s["recovered_in_s"] > 0
               and not s["saturated"] and not s["superseded"] and not s.get("setpoint_moved")]
        values = (row["point_hash"], row["seed"], row["family"], json.dumps(row["point"], sort_keys=True),
                  json.dumps(row["tags"]), row["outcome"], row["time_s"], row["min_clearance_m"],
                  row["path_length_m"], row.get("final_distance_m"), len(sw),
                  sum(1 for s in sw if s["recovered_in_s"] != 0.0), sum(1 for s in sw if s["saturated"]),
                  max(rec, default=None), row.get("wall_s"), json.dumps(row, sort_keys=True))
        self._db.execute(f"INSERT OR REPLACE INTO runs VALUES ({', '.join('?' * len(_COLUMNS))})", values)

    def done_keys(self) -> set[tuple[str, int]]:
        return set(self._db.execute("SELECT point_hash, seed FROM runs"))

    def rows(self, point_hash: str | None = None) -> Iterator[dict[str, Any]]:
        """Full rows (the run summaries) in seed order, of one point or all."""
        q, args = "SELECT summary FROM runs", ()
        if point_hash is not None:
            q, args = q + " WHERE point_hash = ?", (point_hash,)
        for (s,) in self._db.execute(q + " ORDER BY point_hash, seed", args):
            yield json.loads(s)

    def count(self) -> int:
        return self._db.execute("SELECT COUNT(*) FROM runs").fetchone()[0]

    def close(self) -> None:
        self._db.close()

    def __enter__(self) -> "ResultStore":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
