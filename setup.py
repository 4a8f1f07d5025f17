"""ament_python package radar_bias_ros (installed into the venv by tools/bootstrap.sh, or by colcon)."""

import sys
from glob import glob
from pathlib import Path

from setuptools import Distribution, find_packages, setup
from setuptools.command.build_py import build_py

package_name = "radar_bias_ros"


class BuildPyWithKernels(build_py):
    """build_py, then the kernels compiled ahead of time into the built package (core/kernel_aot:
    colcon build, `pip install --no-build-isolation .`), where numba is importable; skipped when
    the module of these sources is built already, and by an editable install (tools/bootstrap.sh
    step 4 builds it beside the sources). Without numba, or when the build fails (no C
    compiler), the install goes on: the JIT or the numpy reference runs, as before."""

    def run(self):
        super().run()
        if getattr(self, "editable_mode", False):
            return
        try:
            import numba  # noqa: F401
        except ImportError:
            print("radar_bias_ros: numba not importable, kernels not compiled ahead of time", file=sys.stderr)
            return
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from radar_bias_ros.core import kernel_aot

        core = Path(self.build_lib) / package_name / "core"
        if kernel_aot.module_path(core).exists():
            return
        try:
            built = kernel_aot.build(core)
        except Exception as exc:  # noqa: BLE001 - an install without them still works
            print(f"radar_bias_ros: kernels not compiled ahead of time ({exc!r}); numba's JIT will run them",
                  file=sys.stderr)
            return
        print(f"radar_bias_ros: kernels compiled ahead of time: {built.name}", file=sys.stderr)


class BinaryDistribution(Distribution):
    """Tagged for this interpreter and platform (the kernels' extension module), not pure Python."""

    def has_ext_modules(self):
        return True


setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(include=[package_name, f"{package_name}.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{package_name}"]),
        (f"share/{package_name}", ["package.xml"]),
        (f"share/{package_name}/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    extras_require={"kernels": ["numba>=0.68"]},  # the compiled hot path (core/kernels.py)
    cmdclass={"build_py": BuildPyWithKernels},
    distclass=BinaryDistribution,
    zip_safe=False,  # the kernels' extension module is loaded from a directory
    maintainer="radar_bias_ros developers",
    maintainer_email="radar-bias@example.com",
    description="Online estimation of radar azimuth biases from tracked aircraft, and its geometric accuracy.",
    license="Apache-2.0",
    python_requires=">=3.12",
    entry_points={
        "console_scripts": [
            "bias_estimator = radar_bias_ros.nodes.estimator:main",
            "accuracy_server = radar_bias_ros.nodes.accuracy_server:main",
            "synthetic_radars = radar_bias_ros.nodes.synthetic_radars:main",
            "asterix_bridge = radar_bias_ros.nodes.asterix_bridge:main",
            "radar-bias = radar_bias_ros.cli:main",
        ],
    },
)
