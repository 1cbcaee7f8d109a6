"""The service's version: the software release, as the installed package states it.

It is read from the package's metadata (pyproject.toml's `version`), so it is written once.
Beside it stands `models.MODEL_VERSION`, the version of the mathematics that produced a
number, which every profile and quote records (docs/service.md, "Data and versions"). This
module imports nothing heavy: `riskpricing --version` and `/healthz` read it.
"""

from __future__ import annotations

from importlib import metadata

#: The distribution whose metadata holds the version.
DISTRIBUTION = "riskpricing"


def _installed_version() -> str:
    try:
        return metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:
        # A source tree on the path without `pip install`: there is no release to name.
        return "0+unknown"


#: The software release (e.g. "0.1.0").
SERVICE_VERSION = _installed_version()
