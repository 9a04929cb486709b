"""wheel-legged-manipulation: loco-manipulation toolkit for an arm-equipped wheel-legged robot.

The subpackages are the repository's top-level folders, mapped into this namespace by
pyproject.toml: `wlm.robot_description`, `wlm.sim`, `wlm.tasks`, `wlm.wbc`, `wlm.learning`,
`wlm.hybrid` and `wlm.experiments` (the `wlm` command line).
"""

from pathlib import Path as _Path

_tree = _Path(__file__).resolve().parent.parent
# a source tree (a checkout, or its copy in a Ray working_dir): the subpackages are the folders
# beside this one, whichever checkout the environment has installed; an installed package is
# left as it is (None)
SOURCE_TREE: _Path | None = (_tree if (_tree / "pyproject.toml").is_file()
                             and (_tree / "sim" / "__init__.py").is_file() else None)
if SOURCE_TREE is not None:
    __path__.append(str(SOURCE_TREE))
