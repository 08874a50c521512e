"""Where the files tirevs ships beside its code are: the configurations and the DBC files.

The repository keeps them at its top level (``configs/``, ``dbc/``); the package reaches them
as ``tirevs/share/configs`` and ``tirevs/share/dbc``, two symbolic links to those folders,
which setuptools follows, so that a wheel carries the files themselves (package data) and a
source checkout or an editable install sees the repository's. Either way the files are found
through :func:`importlib.resources.files`, as plain paths on the file system (the DBC loader
and the configs' relative paths need real files: tirevs is not run from a zip).
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path
from typing import Final

__all__ = ["CONFIG_DIR", "DBC_DIR", "SHARE_DIR"]

#: the folder of the shipped data files, inside the installed package
SHARE_DIR: Final = Path(str(files("tirevs") / "share"))
#: the shipped configurations: service configs, the paper's truck, scenarios, Table III
CONFIG_DIR: Final = SHARE_DIR / "configs"
#: the shipped DBC files of the input and output messages
DBC_DIR: Final = SHARE_DIR / "dbc"
