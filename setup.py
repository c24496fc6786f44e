"""Build of koopenv's one C extension, the compiled decision period (koopenv/envs/_kernel.c).

Everything else is in pyproject.toml. The extension is optional: without a C compiler the
install succeeds and the env runs on its numpy reference path (koopenv.envs.kernel warns).
With a compiler that supports OpenMP, large batches of cars are split over threads
(OMP_NUM_THREADS sets how many); the results are the same either way.
"""

import sys
import tempfile
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

# No fused multiply-adds: the kernel must round as the numpy reference does.
FLAGS = ["/fp:precise"] if sys.platform == "win32" else ["-O2", "-ffp-contract=off",
                                                         "-fno-fast-math"]
OPENMP_TEST = "#include <omp.h>\nint main(void) { return omp_get_max_threads() > 0 ? 0 : 1; }\n"


class BuildExt(build_ext):
    """Adds OpenMP where the compiler has it."""

    def build_extensions(self) -> None:
        if self.compiler.compiler_type == "unix" and self._has_openmp():
            for ext in self.extensions:
                ext.extra_compile_args.append("-fopenmp")
                ext.extra_link_args.append("-fopenmp")
        super().build_extensions()

    def _has_openmp(self) -> bool:
        with tempfile.TemporaryDirectory() as tmp:
            src = Path(tmp) / "omp_test.c"
            src.write_text(OPENMP_TEST)
            try:
                objs = self.compiler.compile([str(src)], output_dir=tmp,
                                             extra_postargs=["-fopenmp"])
                self.compiler.link_executable(objs, str(Path(tmp) / "omp_test"),
                                              extra_postargs=["-fopenmp"])
            except Exception:  # any compile or link failure: build without OpenMP
                return False
        return True


setup(ext_modules=[Extension("koopenv.envs._kernel", ["koopenv/envs/_kernel.c"],
                             extra_compile_args=FLAGS, optional=True)],
      cmdclass={"build_ext": BuildExt})
