"""Write python/lvadcore/data/model_tables.md, the packaged copy of docs/model.md's assumptions and
calibration tables that `lvadcore reproduce` puts in its report when lvadcore is installed without
the source tree. Run after editing either table: `python scripts/sync_model_tables.py`."""

from __future__ import annotations

from pathlib import Path

from lvadcore.reproduce_report import PACKAGED_TABLES, model_tables, packaged_tables_text

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    tables = model_tables((ROOT / "docs" / "model.md").read_text(encoding="utf-8"))
    PACKAGED_TABLES.write_text(packaged_tables_text(tables), encoding="utf-8")
    print(f"wrote {PACKAGED_TABLES} ({', '.join(tables)})")


if __name__ == "__main__":
    main()
