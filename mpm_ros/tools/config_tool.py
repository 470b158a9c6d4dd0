"""``mpm-config``: write a robot config from a URDF (``init``), and explain one (``check``).

``mpm-config init ROBOT.urdf [--srdf F] [--feet LEFT,RIGHT] [--out robot.toml]`` guesses the
feet, the soles, a standing nominal and the skip pairs (:mod:`mpm_ros.core.robot_setup`),
writes a commented config, prints what it guessed and what to check, checks the config and
draws the nominal to ``robot.png`` beside it (the soles outlined, the support polygon, the
COM). ``mpm-config check robot.toml`` loads a config and prints one line per finding: mass and
collision geometry, default-bounded joints, each sole's height and tilt at the nominal, the
nominal holdable (the wrench QP), its COM margin, the pairs within the collision margin.

Exit codes: 0 done (``check``: no failure), 1 ``check`` found a failure (a config that does not
load is one), 2 bad input (one line, never a traceback).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
import logging
from pathlib import Path
import sys

import numpy as np

from mpm_ros.core.errors import MpmError
from mpm_ros.core.problem import PostureProblem
from mpm_ros.core.robot import RobotModel, load_robot_config
from mpm_ros.core.robot_setup import Finding, check_config, propose_config
from mpm_ros.tools.entry import exit_with

PROG = 'mpm-config'
TO_CHECK = (
    'the feet and their sole rectangles (the dark outlines in the picture): each sole should '
    'be where the foot touches the floor',
    'the nominal: a posture you want suggestions near (edit [nominal.joints])',
    'skip_pairs: each listed pair is never checked; delete a line to check that pair',
    'joint limits: a continuous joint is bounded to [-pi, pi] unless [limits] narrows it',
)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (subcommands init and check)."""
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest='command', required=True)
    init = commands.add_parser('init', help='write a config for a URDF')
    init.add_argument('urdf', help='the robot (URDF file)')
    init.add_argument('--srdf', default=None,
                      help='an SRDF: its disable_collisions are skipped and a group_state is '
                           'the nominal')
    init.add_argument('--srdf-state', default=None,
                      help='the SRDF group_state used as the nominal (default: the first)')
    init.add_argument('--feet', default=None, metavar='LEFT,RIGHT',
                      help='the two foot links (default: found from the geometry)')
    init.add_argument('--out', default='robot.toml', help='the config written')
    init.add_argument('--png', default=None,
                      help='the picture of the nominal (default: the config name with .png; '
                           'needs the [viz] extra)')
    init.add_argument('--no-png', action='store_true', help='draw no picture')
    init.add_argument('--force', action='store_true', help='overwrite an existing config')
    check = commands.add_parser('check', help='load, validate and explain a config')
    check.add_argument('config', help='the robot config (TOML)')
    return parser


def _feet(text: str | None) -> tuple[str, str] | None:
    if text is None:
        return None
    names = [n.strip() for n in text.split(',')]
    if len(names) != 2 or not all(names):
        raise MpmError(f'--feet takes two link names, LEFT,RIGHT; got {text!r}')
    return names[0], names[1]


def draw_nominal(config: Path, path: Path) -> Path:
    """The config's nominal (soles outlined, support polygon, COM) drawn to ``path``."""
    from mpm_ros.viz.gallery import cost_label
    from mpm_ros.viz.grid import render_postures

    problem = PostureProblem(RobotModel(load_robot_config(config)))
    kin = problem.kinematics.at(problem.nominal_x)
    soles = [np.array([target.act(corner) for corner in foot.corners()])
             for target, foot in zip(problem.foot_targets, problem.robot.config.feet)]
    label = cost_label(f'{problem.robot.config.name} nominal', problem.cost(problem.nominal_x),
                       note=f'COM {problem.support.com_margin(kin) * 1000:.0f} mm inside')
    return render_postures(problem, [(label, problem.nominal_x)], path, ground_outlines=soles)


def _print_findings(findings: Sequence[Finding]) -> bool:
    for finding in findings:
        print(finding.line())
    return not any(f.level == 'fail' for f in findings)


def init(args: argparse.Namespace) -> int:
    """Write the config, print the guesses and the check, draw the picture."""
    out = Path(args.out)
    if out.exists() and not args.force:
        raise MpmError(f'{out} exists; choose another --out or pass --force')
    if not out.parent.is_dir():
        raise MpmError(f'the folder of --out does not exist: {out.parent}')
    proposal = propose_config(Path(args.urdf), out, srdf=Path(args.srdf) if args.srdf else None,
                              feet=_feet(args.feet), srdf_state=args.srdf_state)
    out.write_text(proposal.text)
    print(f'wrote {out}; guessed:')
    for note in proposal.notes:
        print(f'  {note}')
    print(f'  skip_pairs: {len(proposal.skip_pairs)} (each with its reason as a comment)')
    print('check:')
    for item in TO_CHECK:
        print(f'  {item}')
    print(f'{PROG} check {out}:')
    passed = _print_findings(check_config(out))
    if not args.no_png:
        png = Path(args.png) if args.png else out.with_suffix('.png')
        try:
            draw_nominal(out, png)
            print(f'drew {png}')
        except ImportError as exc:
            print(f"no picture: it needs matplotlib: pip install 'mpm_ros[viz]' ({exc})")
    return 0 if passed else 1


def check(args: argparse.Namespace) -> int:
    """Print the findings of a config; 1 when one fails or the config does not load."""
    try:
        findings = check_config(Path(args.config))
    except MpmError as exc:
        print(Finding('fail', str(exc)).line())
        return 1
    return 0 if _print_findings(findings) else 1


def run(argv: Sequence[str] | None = None) -> int:
    """Parse and run a subcommand; returns the exit code."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format=f'{PROG}: warning: %(message)s')
    try:
        return init(args) if args.command == 'init' else check(args)
    except (MpmError, OSError) as exc:
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return 2


def main(argv: Sequence[str] | None = None) -> None:
    """Console-script entry point."""
    exit_with(run, argv)


if __name__ == '__main__':
    main()
