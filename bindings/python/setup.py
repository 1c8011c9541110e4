"""Builds libvoxkin.so with cargo and puts it inside the package.

`pip install ./bindings/python` runs this from a checkout: the Rust
library is built in release mode from the repository two levels up (or
``VOXKIN_SOURCE_DIR``), in ``CARGO_TARGET_DIR`` when set, and copied next
to ``voxkin/__init__.py``; the wheel is tagged for this platform (it
carries a native library) but not for one Python version (ctypes, no
extension module).
"""
import os
import shutil
import subprocess
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py
from setuptools.dist import Distribution

try:
    from wheel.bdist_wheel import bdist_wheel
except ImportError:  # pragma: no cover
    bdist_wheel = None

HERE = Path(__file__).resolve().parent


def build_library() -> Path:
    src = Path(os.environ.get("VOXKIN_SOURCE_DIR", HERE.parents[1]))
    manifest = src / "Cargo.toml"
    if not manifest.is_file():
        raise SystemExit(
            f"voxkin: no Cargo.toml at {manifest}; build from a checkout of the repository "
            "or set VOXKIN_SOURCE_DIR to one"
        )
    cargo = shutil.which("cargo") or str(Path.home() / ".cargo" / "bin" / "cargo")
    if not Path(cargo).is_file():
        raise SystemExit("voxkin: cargo not found; install Rust (https://rustup.rs) and retry")
    # The library alone: no CLI dependencies.
    cmd = [cargo, "build", "--release", "--lib", "--no-default-features", "--manifest-path", str(manifest)]
    print("voxkin:", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True, cwd=src)
    target = Path(os.environ.get("CARGO_TARGET_DIR", src / "target"))
    if not target.is_absolute():
        target = src / target
    lib = target / "release" / "libvoxkin.so"
    if not lib.is_file():
        raise SystemExit(f"voxkin: cargo finished but {lib} is missing")
    return lib


class BuildWithLibrary(build_py):
    def run(self):
        super().run()
        dest = Path(self.build_lib) / "voxkin"
        dest.mkdir(parents=True, exist_ok=True)
        shutil.copy2(build_library(), dest / "libvoxkin.so")


class NativeDistribution(Distribution):
    def has_ext_modules(self):
        return True


cmdclass = {"build_py": BuildWithLibrary}
if bdist_wheel is not None:

    class PlatformWheel(bdist_wheel):
        def get_tag(self):
            _, _, plat = super().get_tag()
            return "py3", "none", plat

    cmdclass["bdist_wheel"] = PlatformWheel

setup(cmdclass=cmdclass, distclass=NativeDistribution)
