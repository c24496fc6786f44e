"""Build of koopenv's one C extension, the compiled decision period (koopenv/envs/_kernel.c).

Everything else is in pyproject.toml. The extension is optional: without a C compiler the
install succeeds and the env runs on its numpy reference path (koopenv.envs.kernel warns).
"""

import sys

from setuptools import Extension, setup

# No fused multiply-adds: the kernel must round as the numpy reference does.
FLAGS = ["/fp:precise"] if sys.platform == "win32" else ["-O2", "-ffp-contract=off",
                                                         "-fno-fast-math"]

setup(ext_modules=[Extension("koopenv.envs._kernel", ["koopenv/envs/_kernel.c"],
                             extra_compile_args=FLAGS, optional=True)])
