"""Write the committed model files from the spec: `python -m wlm.robot_description.generate`."""

from __future__ import annotations

import argparse
from pathlib import Path

from .mjcf import MjcfOptions, to_mjcf
from .spec import DEFAULT_SPEC, RobotSpec
from .urdf import to_urdf

MODELS_DIR = Path(__file__).resolve().parent / "models"
URDF_PATH = MODELS_DIR / "wheel_legged_arm.urdf"
MJCF_PATH = MODELS_DIR / "wheel_legged_arm.xml"


def rendered(spec: RobotSpec = DEFAULT_SPEC, opts: MjcfOptions | None = None) -> dict[Path, str]:
    """The text each committed model file must hold."""
    return {URDF_PATH: to_urdf(spec), MJCF_PATH: to_mjcf(spec, opts)}


def stale_files(spec: RobotSpec = DEFAULT_SPEC) -> list[Path]:
    """Committed model files whose text differs from what the spec generates."""
    return [p for p, text in rendered(spec).items() if not p.exists() or p.read_text() != text]


def write(spec: RobotSpec = DEFAULT_SPEC) -> list[Path]:
    MODELS_DIR.mkdir(parents=True, exist_ok=True)
    for path, text in rendered(spec).items():
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(text)
        tmp.replace(path)
    return list(rendered(spec))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--check", action="store_true", help="exit 1 if the committed files are stale")
    args = ap.parse_args(argv)
    if args.check:
        stale = stale_files()
        for p in stale:
            print(f"stale: {p} (run python -m wlm.robot_description.generate)")
        return 1 if stale else 0
    for p in write():
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
