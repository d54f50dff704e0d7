"""Packaging that pyproject.toml cannot declare: the top-level models/ folder installed as symilc/models/.

Every other setting is in pyproject.toml.
"""

from setuptools import find_namespace_packages, setup

setup(
    packages=[*find_namespace_packages(include=["symilc", "symilc.*"]), "symilc.models"],
    package_dir={"symilc.models": "models"},
    package_data={"symilc.models": ["*.py"]},
)
