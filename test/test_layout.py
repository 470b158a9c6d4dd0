"""What import-linter cannot see: the core imports, at run time, without rclpy, matplotlib or dask.

The import rules themselves (tools > ros > viz > core, and no ROS 2, matplotlib or dask named by
any import in the core) are the contracts in ``.importlinter``, checked by ``lint-imports`` in
``make lint``. Only running the imports shows what no import statement names (a module loaded by
name, a dependency that pulls rclpy in), and the public API is a matter of values, not imports.
"""

import configparser
import importlib.machinery
import json
import os
from pathlib import Path
import subprocess
import sys
import textwrap

import mpm_ros
import mpm_ros.core

PACKAGE = Path(mpm_ros.__file__).parent
# The packages the core must not import: the forbidden list of the contract in .importlinter.
CONTRACTS = configparser.ConfigParser()
CONTRACTS.read(Path(__file__).parents[1] / '.importlinter')
BLOCKED = tuple(CONTRACTS['importlinter:contract:plain-core']['forbidden_modules'].split())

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


def test_every_core_module_imports_without_rclpy_matplotlib_or_dask():
    assert {'rclpy', 'sensor_msgs', 'matplotlib', 'dask'} <= set(BLOCKED)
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


def test_the_public_api_is_the_cores():
    assert set(mpm_ros.core.__all__) <= set(mpm_ros.__all__)
    for name in mpm_ros.__all__:
        assert getattr(mpm_ros, name) is not None
    for name in mpm_ros.core.__all__:
        assert getattr(mpm_ros, name) is getattr(mpm_ros.core, name)
    assert {'PostureSpec', 'RunConfig', 'Search', 'run_search', 'FunctionSpec', 'SqpSolver',
            'default_config_path', 'Obstacle', 'MpmError'} <= set(mpm_ros.__all__)
