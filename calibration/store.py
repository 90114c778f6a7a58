"""A crash-safe SQLite store of DOE campaigns (stdlib ``sqlite3``).

Three tables:

- ``campaign``: one line per campaign name, with the canonical JSON of its spec and the SHA-256 of that JSON.
  Opening a name that exists with another spec is an error that names the keys that differ, so a store never
  mixes the rows of two different designs under one name.
- ``rows``: one line per (campaign, row, seed) — the primary key, so no row can be stored twice — with the row's
  parameters, status (``pending`` / ``done``), responses and provenance as JSON.
- ``campaign_values``: named JSON values of a campaign that are not inputs but must stay the same over every
  command that runs it — the one time step of the whole campaign (``dt``), the batches a wall-time limit stopped
  with their checkpoints (``interrupted_batches``), the progress of each worker (``progress.<worker>``).

Row numbers are the design's, from 0, as on the screen and in the exported CSV.

All (row, seed) lines of a campaign are inserted as ``pending`` when it is first opened; a finished batch turns
its lines ``done`` in one transaction. A process killed at any point (SIGKILL included) leaves every line either
pending (its batch is run again on resume) or done with its results: none lost, none run twice. The database uses
SQLite's write-ahead journal, which makes each commit atomic and durable against a killed writer.
"""

from __future__ import annotations

import csv
import hashlib
import json
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path

from warpdem.errors import WarpDEMError

PENDING, DONE = "pending", "done"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS campaign (
    name TEXT PRIMARY KEY,
    spec_hash TEXT NOT NULL,
    spec_json TEXT NOT NULL,
    created REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS rows (
    campaign TEXT NOT NULL REFERENCES campaign(name),
    row INTEGER NOT NULL,
    seed INTEGER NOT NULL,
    replicate INTEGER NOT NULL,
    params_json TEXT NOT NULL,
    status TEXT NOT NULL,
    responses_json TEXT,
    provenance_json TEXT,
    finished REAL,
    PRIMARY KEY (campaign, row, seed)
);
CREATE TABLE IF NOT EXISTS campaign_values (
    campaign TEXT NOT NULL REFERENCES campaign(name),
    key TEXT NOT NULL,
    value_json TEXT NOT NULL,
    updated REAL NOT NULL,
    PRIMARY KEY (campaign, key)
);
"""


class StoreError(WarpDEMError):
    """A store that cannot hold the campaign asked of it (another spec under the same name, unreadable file)."""


def canonical_json(obj) -> str:
    """JSON with sorted keys and no spaces: equal specs give equal text (and hash)."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=_default)


def _default(v):
    if hasattr(v, "tolist"):
        return v.tolist()
    if hasattr(v, "item"):
        return v.item()
    raise TypeError(f"not JSON serialisable: {type(v).__name__}")


def spec_hash(spec: dict) -> str:
    """SHA-256 (hex) of the canonical JSON of a campaign spec."""
    return hashlib.sha256(canonical_json(spec).encode()).hexdigest()


def spec_differences(old: dict, new: dict, prefix: str = "") -> list[str]:
    """Dotted keys where two specs differ, each as ``key: old -> new``."""
    out = []
    for key in sorted(set(old) | set(new), key=str):
        name = f"{prefix}{key}"
        a, b = old.get(key, "<absent>"), new.get(key, "<absent>")
        if isinstance(a, dict) and isinstance(b, dict):
            out += spec_differences(a, b, name + ".")
        elif canonical_json(a) != canonical_json(b):
            out.append(f"{name}: {canonical_json(a)} -> {canonical_json(b)}")
    return out


@dataclass
class StoredRow:
    """One (row, seed) line of a campaign: ``params`` are the scene parameters it runs with."""

    row: int
    seed: int
    replicate: int
    params: dict
    status: str
    responses: dict | None
    provenance: dict | None


class CampaignStore:
    """The SQLite file at ``path`` (created if absent). Use as a context manager or call :meth:`close`."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if self.path.exists() and self.path.is_dir():
            raise StoreError(f"store {str(self.path)!r} is a directory, not an SQLite file")
        try:  # the folder is created as `run --out` creates its own
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise StoreError(f"store {str(self.path)!r}: cannot create folder {str(self.path.parent)!r} "
                             f"({err.strerror or err})") from None
        try:
            self.db = sqlite3.connect(self.path, timeout=30.0, isolation_level=None)
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.execute("PRAGMA synchronous=FULL")
            self.db.executescript(_SCHEMA)
        except sqlite3.DatabaseError as err:
            raise StoreError(f"store {str(self.path)!r} is not a readable SQLite database ({err})") from None

    def close(self) -> None:
        self.db.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # --- campaigns -------------------------------------------------------------------------------------------

    def open_campaign(self, name: str, spec: dict, tasks) -> None:
        """Register campaign ``name`` with ``spec`` and its (row, seed, replicate, params) ``tasks``, or check
        that the stored one is the same spec. Another spec under the same name is a :class:`StoreError`."""
        h = spec_hash(spec)
        cur = self.db.execute("SELECT spec_hash, spec_json FROM campaign WHERE name = ?", (name,)).fetchone()
        if cur is not None:
            if cur[0] != h:
                diff = spec_differences(json.loads(cur[1]), json.loads(canonical_json(spec)))
                raise StoreError(f"store {str(self.path)!r} holds campaign {name!r} with another spec; differences: "
                                 + "; ".join(diff or ["(hash only)"])
                                 + ". Use another --store file or campaign name to run the new spec.")
            return
        with self._transaction():
            self.db.execute("INSERT INTO campaign VALUES (?, ?, ?, ?)", (name, h, canonical_json(spec), time.time()))
            self.db.executemany(
                "INSERT INTO rows (campaign, row, seed, replicate, params_json, status) VALUES (?, ?, ?, ?, ?, ?)",
                [(name, int(r), int(s), int(k), canonical_json(p), PENDING) for r, s, k, p in tasks])

    def campaigns(self) -> list[str]:
        return [r[0] for r in self.db.execute("SELECT name FROM campaign ORDER BY created")]

    def spec(self, name: str) -> dict:
        cur = self.db.execute("SELECT spec_json FROM campaign WHERE name = ?", (name,)).fetchone()
        if cur is None:
            raise StoreError(f"store {str(self.path)!r} has no campaign {name!r} (it has: {', '.join(self.campaigns()) or 'none'})")
        return json.loads(cur[0])

    def set_value(self, name: str, key: str, value) -> None:
        """Store the JSON ``value`` under ``key`` for campaign ``name`` (replacing the previous one)."""
        with self._transaction():
            self.db.execute("INSERT OR REPLACE INTO campaign_values VALUES (?, ?, ?, ?)",
                            (name, key, canonical_json(value), time.time()))

    def value(self, name: str, key: str, default=None):
        """The value stored under ``key`` for campaign ``name``, else ``default``."""
        cur = self.db.execute("SELECT value_json FROM campaign_values WHERE campaign = ? AND key = ?",
                              (name, key)).fetchone()
        return default if cur is None else json.loads(cur[0])

    def values(self, name: str, prefix: str = "") -> dict:
        """Every value of campaign ``name`` whose key starts with ``prefix``, by key."""
        cur = self.db.execute("SELECT key, value_json FROM campaign_values WHERE campaign = ? ORDER BY key", (name,))
        return {k: json.loads(v) for k, v in cur if k.startswith(prefix)}

    # --- rows ------------------------------------------------------------------------------------------------

    def rows(self, name: str, status: str | None = None) -> list[StoredRow]:
        """The campaign's lines ordered by (row, seed), optionally only those of one status."""
        q = "SELECT row, seed, replicate, params_json, status, responses_json, provenance_json FROM rows WHERE campaign = ?"
        args: tuple = (name,)
        if status is not None:
            q += " AND status = ?"
            args += (status,)
        out = []
        for r, s, k, p, st, resp, prov in self.db.execute(q + " ORDER BY row, seed", args):
            out.append(StoredRow(r, s, k, json.loads(p), st,
                                 json.loads(resp) if resp else None, json.loads(prov) if prov else None))
        return out

    def record(self, name: str, results) -> None:
        """Mark a finished batch done in ONE transaction: ``results`` are (row, seed, responses, provenance).
        A line that is already done is an error (it would be a row run twice)."""
        with self._transaction():
            for row, seed, responses, provenance in results:
                cur = self.db.execute(
                    "UPDATE rows SET status = ?, responses_json = ?, provenance_json = ?, finished = ? "
                    "WHERE campaign = ? AND row = ? AND seed = ? AND status = ?",
                    (DONE, canonical_json(responses), canonical_json(provenance), time.time(), name, int(row), int(seed), PENDING))
                if cur.rowcount != 1:
                    raise StoreError(f"campaign {name!r}: row {row} seed {seed} is not pending in {str(self.path)!r} "
                                     "(already done, or not part of the campaign)")

    def _transaction(self):
        db = self.db

        class _Tx:
            def __enter__(self):
                db.execute("BEGIN IMMEDIATE")

            def __exit__(self, exc_type, *exc):
                db.execute("ROLLBACK" if exc_type else "COMMIT")

        return _Tx()

    # --- export ----------------------------------------------------------------------------------------------

    def export_csv(self, name: str, path: str | Path) -> Path:
        """One CSV line per (row, seed): row, seed, replicate, status, the parameters (their names), the responses
        (``response.<name>``) and the provenance (``provenance.<key>``)."""
        lines = self.rows(name)
        pkeys = sorted({k for r in lines for k in r.params})
        rkeys = sorted({k for r in lines for k in (r.responses or {})})
        vkeys = sorted({k for r in lines for k in (r.provenance or {})})
        path = Path(path)
        with open(path, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(["row", "seed", "replicate", "status"] + pkeys + [f"response.{k}" for k in rkeys] + [f"provenance.{k}" for k in vkeys])
            for r in lines:
                w.writerow([r.row, r.seed, r.replicate, r.status] + [r.params.get(k, "") for k in pkeys]
                           + [(r.responses or {}).get(k, "") for k in rkeys]
                           + [(r.provenance or {}).get(k, "") for k in vkeys])
        return path
