"""The output directory of a robustness study: chunk files written as they finish, resumable.

Layout of ``DIR``: ``study.json`` (the study's description and fingerprint), ``chunks/``
(one Parquet file per finished chunk, ``chunk-START-STOP.parquet``, each written to a
temporary name and renamed, so a file that exists is complete), and the report's files
(:mod:`arssmc.robust_report`). A directory that holds another study (other fingerprint) is
refused; one that holds the same study with some chunks done resumes with the others.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from .core.errors import SpecError
from .robust_engine import RESULT_COLUMNS, Study
from .robust_sample import CONDITION_COLUMNS

SCHEMA = "arssmc.robustness/1"
_INT = {"sample", "noise_seed", "latency_periods"}
_STR = {"trajectory", "controller", "status", "reason", "disturbance"}


def arrow_schema():
    import pyarrow as pa

    cols = []
    for name in (*RESULT_COLUMNS, *CONDITION_COLUMNS):
        cols.append(pa.field(name, pa.int64() if name in _INT else (pa.string() if name in _STR
                                                                    else pa.float64())))
    return pa.schema(cols)


class Store:
    """The chunk files of ``study`` in ``out_dir`` (module docstring)."""

    def __init__(self, out_dir: str | Path, study: Study):
        self.dir = Path(out_dir)
        self.study = study
        self.chunk_dir = self.dir / "chunks"
        meta = self.dir / "study.json"
        if meta.exists():
            try:
                old = json.loads(meta.read_text(encoding="utf-8"))
            except ValueError:
                old = {}
            if old.get("schema") != SCHEMA or old.get("fingerprint") != study.fingerprint():
                raise SpecError("--out", f"{self.dir} holds another study (other spec, distributions, "
                                         "trajectories, controllers, seed, duration or chunk size); "
                                         "remove it or name another directory")
        self.chunk_dir.mkdir(parents=True, exist_ok=True)
        doc = {"schema": SCHEMA, "fingerprint": study.fingerprint(), "study": study.describe()}
        tmp = meta.with_suffix(".tmp")
        tmp.write_text(json.dumps(doc, indent=1, sort_keys=True, default=str) + "\n", encoding="utf-8")
        os.replace(tmp, meta)

    def path(self, chunk: tuple[int, int]) -> Path:
        return self.chunk_dir / f"chunk-{chunk[0]:08d}-{chunk[1]:08d}.parquet"

    def has(self, chunk: tuple[int, int]) -> bool:
        return self.path(chunk).exists()

    def write(self, chunk: tuple[int, int], rows: list[dict]) -> None:
        """Write one finished chunk (complete or not at all)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        schema = arrow_schema()
        table = pa.table({f.name: pa.array([r.get(f.name) for r in rows], type=f.type) for f in schema},
                         schema=schema)
        path = self.path(chunk)
        tmp = path.with_suffix(".tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, path)

    def table(self):
        """Every row of the study's chunks, by sample, trajectory and controller order."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        parts = [pq.read_table(self.path(ch)) for ch in self.study.chunks() if self.has(ch)]
        return pa.concat_tables(parts) if parts else arrow_schema().empty_table()
