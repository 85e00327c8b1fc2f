"""Robot configs: one TOML file per robot in this folder (data only; the loader is `wbc.config`)."""

from pathlib import Path

CONFIG_DIR = Path(__file__).resolve().parent
