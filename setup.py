"""The package list, which pyproject.toml cannot express: the design's top-level folders `plugins/`, `stress/` and
`suites/` install inside the one namespace `harness` (as `harness.plugins`, `harness.stress`, `harness.suites`), so
no other project's `plugins` package can collide with ours. Everything else is in pyproject.toml."""

from setuptools import find_packages, setup

BUILT_INS = ("plugins", "stress", "suites")

packages = find_packages(include=["harness", "harness.*"])
package_dir = {"harness": "harness"}
for folder in BUILT_INS:
    packages += [f"harness.{name}" for name in find_packages(include=[folder, f"{folder}.*"])]
    package_dir[f"harness.{folder}"] = folder

setup(packages=packages, package_dir=package_dir)
