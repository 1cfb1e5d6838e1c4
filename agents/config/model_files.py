"""The arm files a configuration names (URDF, MJCF): where they are, and their text."""

from __future__ import annotations

import sysconfig
from pathlib import Path

from ..errors import ConfigError

# A URDF path that starts with this prefix names a file of the installed
# example-robot-data package (its robots/ folder), e.g. the Franka Panda's
# "example-robot-data:panda_description/urdf/panda.urdf".
ROBOTS_PREFIX = "example-robot-data:"


def resolve(path: str, base: Path | None) -> str:
    """A model file named in a configuration, as an absolute path: relative paths are
    relative to ``base`` (the configuration file's folder), and the prefix
    ``example-robot-data:`` names a file of that installed package."""
    if path.startswith(ROBOTS_PREFIX):
        root = Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
        return str(root / path[len(ROBOTS_PREFIX):])
    p = Path(path).expanduser()
    if not p.is_absolute() and base is not None:
        p = base / p
    return str(p.resolve())


def read(path: str, field: str) -> str:
    """The text of a URDF or MJCF file, or a ConfigError naming ``field`` and the fix."""
    try:
        return Path(path).read_text()
    except FileNotFoundError:
        raise ConfigError(f"{field}: {path}: no such file; give the path of the arm's file "
                          f"(relative to the configuration file)") from None
    except IsADirectoryError:
        raise ConfigError(f"{field}: {path} is a folder; give the arm's file") from None
    except (PermissionError, UnicodeDecodeError) as err:
        raise ConfigError(f"{field}: {path} cannot be read as text ({err})") from None
