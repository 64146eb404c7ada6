"""ament_python package of the pvq nodes; ``ros2 run pvq_nodes <node>`` finds the console scripts below."""

from setuptools import find_packages, setup

PACKAGE = "pvq_nodes"
NODES = (
    "inverter_node",
    "load_meter_node",
    "feeder_solver_node",
    "opf_dispatcher_node",
    "scenario_clock_node",
    "recorder_node",
    "group_node",
    "state_estimator_node",
)

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["data/cases/*", "data/scenarios/*", "data/faults/*", "data/dds/*",
                          "data/capacity/*", "ros/hmi/static/*"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="pvq maintainers",
    maintainer_email="pvq-maintainers@users.noreply.github.com",
    description="pvq SCADA emulation nodes and numerical core",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [f"{node} = {PACKAGE}.nodes.{node}:main" for node in NODES]
        + ["pvq = pvq_nodes.cli:main"],
    },
)
