"""Where the project's shipped files live (one place for every path the code reads).

Everything here is package data of ``pipeline`` (installed with the wheel, so an
installed ``hdhair`` runs offline); in a checkout the repository's ``weights`` is a
link to ``WEIGHTS_DIR``.

- ``ASSETS_DIR``: ``pipeline/assets/`` (the reference bust mesh and the example portrait).
- ``WEIGHTS_DIR``: ``pipeline/weights/`` (the shipped network weights and their model
  card ``README.md``); ``HAIRSEG_WEIGHTS`` the hair segmenter's file in it.
"""
from __future__ import annotations

from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
ASSETS_DIR = PACKAGE_DIR / "assets"
WEIGHTS_DIR = PACKAGE_DIR / "weights"
HAIRSEG_WEIGHTS = WEIGHTS_DIR / "hairseg.pt"
BUST_ASSET = ASSETS_DIR / "bust.npz"
EXAMPLE_IMAGE = ASSETS_DIR / "example_portrait.png"
CURL_MODEL = ASSETS_DIR / "curl_model.json"
