"""ament_python package radar_bias_ros (installed into the venv by tools/bootstrap.sh, or by colcon)."""

from glob import glob

from setuptools import find_packages, setup

package_name = "radar_bias_ros"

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
    zip_safe=True,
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
