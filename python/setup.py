"""Builds the msr-client package with the C library beside it: `pip install ./python`
after `cargo build --release` copies target/release/libmsr_client.so into the package
(set MSR_CLIENT_LIB to take another build)."""

import os
import shutil

from setuptools import setup
from setuptools.command.build_py import build_py


class WithLibrary(build_py):
    def run(self):
        super().run()
        here = os.path.dirname(os.path.abspath(__file__))
        lib = os.environ.get(
            "MSR_CLIENT_LIB",
            os.path.join(here, "..", "target", "release", "libmsr_client.so"),
        )
        if not os.path.isfile(lib):
            raise SystemExit(
                f"msr-client: {lib} is missing: build it first with `cargo build --release` "
                "(or set MSR_CLIENT_LIB to the library's path)"
            )
        dest = os.path.join(self.build_lib, "msr_client")
        os.makedirs(dest, exist_ok=True)
        shutil.copy(lib, os.path.join(dest, "libmsr_client.so"))


setup(cmdclass={"build_py": WithLibrary})
