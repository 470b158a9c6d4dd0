"""The layers: the core imports without rclpy, matplotlib or dask, and imports no other layer."""

import ast
import importlib.machinery
import json
import os
from pathlib import Path
import subprocess
import sys
import textwrap

import pytest

import mpm_ros
import mpm_ros.core

PACKAGE = Path(mpm_ros.__file__).parent
LAYERS = ('core', 'ros', 'viz', 'tools')
# What each layer may import of the others (the rule in each subpackage's __init__).
ALLOWED = {'core': set(), 'viz': {'core'}, 'ros': {'core', 'viz'},
           'tools': {'core', 'ros', 'viz'}}
BLOCKED = ('rclpy', 'rcl_interfaces', 'builtin_interfaces', 'geometry_msgs', 'sensor_msgs',
           'std_msgs', 'std_srvs', 'trajectory_msgs', 'visualization_msgs', 'matplotlib', 'dask',
           'distributed')

# Imports every core module with BLOCKED made unimportable; prints what got imported.
IMPORT_CORE = textwrap.dedent("""
    import importlib, json, pkgutil, sys
    import importlib.abc

    BLOCKED = set(sys.argv[1].split(','))

    class Blocker(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split('.')[0] in BLOCKED:
                raise ImportError(f'{name} is blocked by test_layout')
            return None

    sys.meta_path.insert(0, Blocker())
    import mpm_ros.core
    modules = sorted(m.name for m in pkgutil.walk_packages(mpm_ros.core.__path__,
                                                           'mpm_ros.core.'))
    for name in modules:
        importlib.import_module(name)
    import mpm_ros
    print(json.dumps({'modules': modules,
                      'loaded': sorted(m for m in sys.modules if m.startswith('mpm_ros'))}))
""")


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix('').parts
    return '.'.join(parts[:-1] if parts[-1] == '__init__' else parts)


def imported_layers(path: Path) -> set[str]:
    """The mpm_ros layers a module imports, wherever the import stands (lazy ones too)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module] + [f'{node.module}.{alias.name}' for alias in node.names]
        for name in names:
            parts = name.split('.')
            if parts[0] == 'mpm_ros' and len(parts) > 1 and parts[1] in LAYERS:
                found.add(parts[1])
    return found


def test_every_core_module_imports_without_rclpy_matplotlib_or_dask():
    done = subprocess.run([sys.executable, '-c', IMPORT_CORE, ','.join(BLOCKED)],
                          env=dict(os.environ), capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout.splitlines()[-1])
    # Python modules and compiled extensions (the kernel, mpm_ros/core/_native.*.so).
    compiled = [module_name(p.with_name(p.name.split('.')[0] + '.py'))
                for p in (PACKAGE / 'core').rglob('*')
                if any(p.name.endswith(s) for s in importlib.machinery.EXTENSION_SUFFIXES)]
    on_disk = sorted({module_name(p) for p in (PACKAGE / 'core').rglob('*.py')} | set(compiled))
    assert report['modules'] == [m for m in on_disk if m != 'mpm_ros.core']
    assert 'mpm_ros.core.problem' in report['modules']
    assert not [m for m in report['loaded'] if m.split('.')[1:2] in (['ros'], ['viz'],
                                                                      ['tools'])]


@pytest.mark.parametrize('layer', LAYERS)
def test_layers_import_only_what_their_rule_allows(layer):
    for path in sorted((PACKAGE / layer).rglob('*.py')):
        others = imported_layers(path) - {layer}
        assert others <= ALLOWED[layer], f'{path.relative_to(PACKAGE)} imports {others}'


def test_the_public_api_is_the_cores():
    assert set(mpm_ros.core.__all__) <= set(mpm_ros.__all__)
    for name in mpm_ros.__all__:
        assert getattr(mpm_ros, name) is not None
    for name in mpm_ros.core.__all__:
        assert getattr(mpm_ros, name) is getattr(mpm_ros.core, name)
    assert {'PostureSpec', 'RunConfig', 'Search', 'run_search', 'FunctionSpec', 'SqpSolver',
            'default_config_path', 'Obstacle', 'MpmError'} <= set(mpm_ros.__all__)
