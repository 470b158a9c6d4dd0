"""The package in a ROS 2 workspace, as a ROS user builds and runs it.

A copy of the source tree in ``<tmp>/ws/src/mpm_ros``, ``colcon build`` (colcon from PyPI, run
with this interpreter, as the README says), ``. install/setup.bash``, then the executables that
``ros2 run mpm_ros ...`` starts (``install/mpm_ros/lib/mpm_ros/``; the PyPI wheels have no
``ros2`` CLI, so the lookup is done here the way ``ros2 run`` does it) with the shipped parameters
files, on the session's private domain under their own namespace. Also without a build: the
parameters files hold every declared parameter at its default, and package.xml (or the README's
pip line) names every library the package imports.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from dataclasses import dataclass
import importlib.metadata
import os
from pathlib import Path
import re
import shutil
import subprocess
import sys
import threading
from typing import Any
import urllib.request
import xml.etree.ElementTree as ElementTree

from node_harness import (
    DISCOVERY_TIMEOUT_S,
    STARTUP_TIMEOUT_S,
    Collector,
    NodeProcess,
    RosProcess,
    served,
    wait_future,
)
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from std_msgs.msg import String
import yaml

from mpm_ros.core.robot import DEFAULT_CONFIG_NAME
from mpm_ros.ros.node import PARAMETERS as SUGGESTER_PARAMETERS
from mpm_ros.ros.operator import declared_parameters

SOURCE = Path(__file__).resolve().parents[1]
PACKAGE = 'mpm_ros'
NAMESPACE = 'workspace'
# colcon's own run takes about 4 s here; the rest is margin for a loaded machine.
BUILD_TIMEOUT_S = 600.0
SOURCING_TIMEOUT_S = 60.0
# Left out of the copy: what a fresh clone does not have.
NOT_CLONED = shutil.ignore_patterns('.git', '.venv', '__pycache__', '*.pyc', '*.egg-info',
                                    '.pytest_cache', '.mypy_cache', '.ruff_cache',
                                    '.hypothesis', 'build', 'install', 'log')
# The parameter whose default is a path that depends on where the package is installed: the
# files leave it commented out (as '# robot_config: <prefix>/share/mpm_ros/urdf/...').
INSTALL_DEPENDENT = 'robot_config'

# Every library the package imports, by its rosdep key in package.xml ...
ROSDEP_KEYS = {
    'rclpy': 'rclpy', 'rcl_interfaces': 'rcl_interfaces',
    'builtin_interfaces': 'builtin_interfaces', 'geometry_msgs': 'geometry_msgs',
    'sensor_msgs': 'sensor_msgs', 'std_msgs': 'std_msgs', 'std_srvs': 'std_srvs',
    'trajectory_msgs': 'trajectory_msgs', 'visualization_msgs': 'visualization_msgs',
    'pinocchio': 'pinocchio', 'coal': 'coal', 'numpy': 'python3-numpy',
    'scipy': 'python3-scipy', 'matplotlib': 'python3-matplotlib',
    'yourdfpy': 'python3-yourdfpy-pip', 'domain_coordinator': 'domain_coordinator',
}
# ... or, without a rosdep key, by its PyPI distribution, on the README's pip line.
PIP_ONLY = {
    'threadpoolctl': 'threadpoolctl', 'osqp': 'osqp', 'daqp': 'daqp', 'viser': 'viser',
    'distributed': 'dask', 'playwright': 'playwright',
}


@dataclass(frozen=True)
class ParametersFile:
    """A shipped parameters file: its node key, its values, the names left commented out."""

    node_key: str
    values: dict[str, Any]
    commented: dict[str, str]

    @classmethod
    def read(cls, path: Path) -> ParametersFile:
        text = path.read_text()
        [(node_key, body)] = yaml.safe_load(text).items()
        commented = dict(re.findall(r'^ +# (\w+): (\S+)$', text, flags=re.MULTILINE))
        return cls(node_key, dict(body['ros__parameters']), commented)


def suggester_defaults() -> dict[str, Any]:
    return {name: option.parameter_default for name, option in SUGGESTER_PARAMETERS.items()}


def operator_defaults() -> dict[str, Any]:
    return {name: default for name, default, _ in declared_parameters()}


@pytest.mark.parametrize('file_name, node_name, defaults', [
    ('suggester.yaml', 'posture_suggester', suggester_defaults),
    ('operator.yaml', 'posture_operator', operator_defaults),
])
def test_the_parameters_files_hold_every_parameter_at_its_default(file_name, node_name,
                                                                    defaults):
    shipped = ParametersFile.read(SOURCE / 'config' / file_name)
    declared = defaults()
    assert shipped.node_key == f'/**/{node_name}'  # the node, in any namespace
    assert set(shipped.values) == set(declared) - {INSTALL_DEPENDENT}
    for name, value in shipped.values.items():
        # Same type too: a ROS parameter declared as a double refuses the integer 2.
        assert (value, type(value)) == (declared[name], type(declared[name])), name
    assert shipped.commented[INSTALL_DEPENDENT].endswith(f'/urdf/{DEFAULT_CONFIG_NAME}')
    assert declared[INSTALL_DEPENDENT].endswith(f'/urdf/{DEFAULT_CONFIG_NAME}')


def imported_libraries() -> set[str]:
    """Top-level modules the package imports, other than the standard library and its own."""
    found = set()
    for path in (SOURCE / PACKAGE).rglob('*.py'):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                found.update(alias.name.split('.')[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                found.add(node.module.split('.')[0])
    return found - set(sys.stdlib_module_names) - {PACKAGE}


def readme_ros_section() -> str:
    text = (SOURCE / 'README.md').read_text()
    return text.split('## In a ROS 2 workspace', 1)[1].split('\n## ', 1)[0]


def test_package_xml_or_the_readme_names_every_imported_library():
    assert imported_libraries() == set(ROSDEP_KEYS) | set(PIP_ONLY)
    root = ElementTree.parse(SOURCE / 'package.xml').getroot()
    run_time = {e.text for e in root if e.tag in ('depend', 'exec_depend')}
    assert set(ROSDEP_KEYS.values()) <= run_time
    assert {e.text for e in root if e.tag == 'test_depend'} >= {
        'python3-pytest', 'python3-colcon-common-extensions'}
    # The README's pip line pins each of the others as setup.py does.
    pinned = {re.split(r'[\[=]', r, maxsplit=1)[0]: r.split(';')[0].strip()
              for r in importlib.metadata.requires(PACKAGE) or []}
    section = readme_ros_section()
    for distribution in PIP_ONLY.values():
        requirement = pinned[distribution]
        assert re.search(rf'\b{re.escape(requirement)}\b', section), requirement


# -- a workspace built with colcon ----------------------------------------------------------


@dataclass(frozen=True)
class Workspace:
    """A built workspace and the environment ``. install/setup.bash`` gives."""

    root: Path
    env: dict[str, str]

    @property
    def prefix(self) -> Path:
        return self.root / 'install' / PACKAGE

    def share(self, *parts: str) -> Path:
        return self.prefix.joinpath('share', PACKAGE, *parts)

    def ros2_run(self, package: str, executable: str) -> Path:
        """The program ``ros2 run package executable`` starts.

        ``lib/<package>/<executable>`` of the first prefix on AMENT_PREFIX_PATH whose ament
        index has the package.
        """
        for prefix in self.env.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
            marker = Path(prefix, 'share', 'ament_index', 'resource_index', 'packages', package)
            if prefix and marker.is_file():
                path = Path(prefix, 'lib', package, executable)
                assert os.access(path, os.X_OK), f'ros2 run finds no executable {path}'
                return path
        raise AssertionError(f'package {package} not found on AMENT_PREFIX_PATH')


def sourced_environment(setup_script: Path) -> dict[str, str]:
    """The environment after sourcing ``setup_script`` in bash."""
    output = subprocess.run(['bash', '-c', '. "$0" >/dev/null && env -0', str(setup_script)],
                            env=dict(os.environ), check=True, capture_output=True,
                            timeout=SOURCING_TIMEOUT_S).stdout
    pairs = (item.split('=', 1) for item in output.decode().split('\0') if '=' in item)
    return dict(pairs)


@pytest.fixture(scope='module')
def workspace(tmp_path_factory) -> Iterator[Workspace]:
    root = tmp_path_factory.mktemp('ros2_ws')
    shutil.copytree(SOURCE, root / 'src' / PACKAGE, ignore=NOT_CLONED)
    # The venv's interpreter runs colcon, hence setup.py: the scripts' shebang is this python.
    build = subprocess.run(
        [sys.executable, '-m', 'colcon', 'build', '--packages-select', PACKAGE],
        cwd=root, env=dict(os.environ, COLCON_HOME=str(root / '.colcon')), text=True,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, timeout=BUILD_TIMEOUT_S)
    assert build.returncode == 0, build.stdout
    yield Workspace(root, sourced_environment(root / 'install' / 'setup.bash'))


def test_colcon_installs_the_executables_where_ros2_run_looks(workspace):
    scripts = [e.name for e in importlib.metadata.distribution(PACKAGE).entry_points
               if e.group == 'console_scripts']
    assert 'mpm_node' in scripts and 'mpm-operator' in scripts
    for name in scripts:
        path = workspace.ros2_run(PACKAGE, name)
        assert path == workspace.prefix / 'lib' / PACKAGE / name
        assert path.read_text().splitlines()[0] == f'#!{sys.executable}', name
    assert not (workspace.prefix / 'bin').exists()
    for shipped in ('package.xml', f'urdf/{DEFAULT_CONFIG_NAME}', 'config/suggester.yaml',
                    'config/operator.yaml'):
        assert workspace.share(shipped).read_bytes() == (SOURCE / shipped).read_bytes()
    # The sourced environment imports the package from the install space, not the checkout
    # (from the workspace's directory: Python puts the current one first on the module path).
    where = subprocess.run([sys.executable, '-c', f'import {PACKAGE}; print({PACKAGE}.__file__)'],
                           env=workspace.env, cwd=workspace.root, check=True,
                           capture_output=True, text=True)
    assert Path(where.stdout.strip()).is_relative_to(workspace.prefix), where.stdout


def read_parameters(client: AsyncParameterClient, names: list[str]) -> dict[str, Any]:
    """Parameter values read through the node's parameter service."""
    assert client.wait_for_services(timeout_sec=DISCOVERY_TIMEOUT_S)
    response = wait_future(client.get_parameters(names), DISCOVERY_TIMEOUT_S, 'get_parameters')
    return {name: parameter_value_to_python(value)
            for name, value in zip(names, response.values)}


def test_the_node_runs_from_the_install_space_with_the_parameters_file(workspace, tmp_path):
    shipped_path = workspace.share('config', 'suggester.yaml')
    shipped = ParametersFile.read(shipped_path)
    # A second file in the shipped file's form, as a user writes one: it is read (a file that
    # only repeats the defaults would not show that), and a later file wins.
    changes = {'time_budget': 1.0, 'strategy': 'nominal', 'suggestions': 3}
    assert all(shipped.values[name] != value for name, value in changes.items())
    override = tmp_path / 'mine.yaml'
    override.write_text(yaml.safe_dump({shipped.node_key: {'ros__parameters': changes}}))
    executable = workspace.ros2_run(PACKAGE, 'mpm_node')
    node = NodeProcess(NAMESPACE, [str(executable)], env=workspace.env, cwd=workspace.root,
                       ros_args=['--params-file', str(shipped_path),
                                 '--params-file', str(override)])
    try:
        names = sorted(SUGGESTER_PARAMETERS)
        values = read_parameters(node.client.parameters, names)
        assert values == dict(shipped.values, robot_config=values[INSTALL_DEPENDENT],
                              **changes)
        # The default robot is the one installed in share/, not the checkout's.
        assert values[INSTALL_DEPENDENT] == str(workspace.share('urdf', DEFAULT_CONFIG_NAME))
        response, doc = node.client.suggest()
        assert served(response, doc), doc
        assert (doc['strategy'], doc['budget_s']) == ('nominal', 1.0), doc
        assert len(doc['suggestions']) <= 3
    finally:
        node.close()
    assert node.process.returncode == 0, node.node.log()


def test_the_operator_page_runs_from_the_install_space_with_its_parameters_file(workspace):
    shipped_path = workspace.share('config', 'operator.yaml')
    shipped = ParametersFile.read(shipped_path)
    suggester = f'/{NAMESPACE}/posture_suggester'
    # -p after the file wins: any free port, and the (absent) suggester of this namespace.
    page = RosProcess([str(workspace.ros2_run(PACKAGE, 'mpm-operator'))], NAMESPACE,
                      ros_args=['--params-file', str(shipped_path)], env=workspace.env,
                      cwd=workspace.root, port=0, suggester=suggester)
    context = rclpy.Context()
    rclpy.init(context=context)
    listener = rclpy.create_node('workspace_page_listener', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(listener)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        target = f'/{NAMESPACE}/posture_operator'
        url = Collector(listener, String, f'{target}/url')
        try:
            url.wait(1, timeout=STARTUP_TIMEOUT_S)
        except AssertionError as exc:
            raise AssertionError('the page did not start:\n' + page.log()) from exc
        with urllib.request.urlopen(url.last().data, timeout=DISCOVERY_TIMEOUT_S) as answer:
            assert answer.status == 200
        names = sorted(operator_defaults())
        values = read_parameters(AsyncParameterClient(listener, target), names)
        assert values == dict(shipped.values, robot_config=values[INSTALL_DEPENDENT], port=0,
                              suggester=suggester)
        assert values[INSTALL_DEPENDENT] == str(workspace.share('urdf', DEFAULT_CONFIG_NAME))
    finally:
        executor.shutdown(timeout_sec=5.0)
        listener.destroy_node()
        rclpy.try_shutdown(context=context)
        spinner.join(timeout=5.0)
        status = page.stop()
    assert status == 0, page.log()
