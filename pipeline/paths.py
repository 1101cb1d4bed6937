"""Where the project's shipped files live (one place for every path the code reads).

- ``ASSETS_DIR``: ``pipeline/assets/`` (the reference bust mesh and the example portrait),
  installed with the package.
- ``WEIGHTS_DIR``: the repository's ``weights/`` folder (the shipped network weights).
"""
from __future__ import annotations

from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
ASSETS_DIR = PACKAGE_DIR / "assets"
WEIGHTS_DIR = PACKAGE_DIR.parent / "weights"
BUST_ASSET = ASSETS_DIR / "bust.npz"
EXAMPLE_IMAGE = ASSETS_DIR / "example_portrait.png"
CURL_MODEL = ASSETS_DIR / "curl_model.json"
