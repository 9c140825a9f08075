"""The repository's configuration files, for tests that need a particular bench."""

from __future__ import annotations

from pathlib import Path

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
#: the paper's ideal bench: every non-ideal effect off
PAPER = CONFIGS / "paper.toml"
