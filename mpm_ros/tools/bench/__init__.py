"""``mpm-bench``: the paper's evaluation (section IV) on our WAREC-1, and a speed experiment.

One module per idea, each read on its own:

* :mod:`~mpm_ros.tools.bench.presets`: what a sweep runs (scenarios S1/S2, presets, tasks);
* :mod:`~mpm_ros.tools.bench.sweep`: running it (a task per Dask worker, resuming, each run's
  CSV row, the speed experiment);
* :mod:`~mpm_ros.tools.bench.results`: the CSV files between the two (columns, reading,
  appending);
* :mod:`~mpm_ros.tools.bench.report`: the summaries, the verdicts, the tables and the plots;
* :mod:`~mpm_ros.tools.bench.command`: the command line, which ties them together.

The names below are the ones the command line, the tests and other tools use.
"""

from mpm_ros.tools.bench.command import build_parser, main, preset_of
from mpm_ros.tools.bench.presets import (
    BAR,
    CLOSENESS_WEIGHT,
    PRESETS,
    SCENARIOS,
    Preset,
    Task,
    configurations,
    estimate_s,
    scenario_spec,
    tasks_of,
)
from mpm_ros.tools.bench.report import (
    SPEED_SUMMARY_FIELDS,
    SUMMARY_FIELDS,
    auto_goal,
    markdown_tables,
    ratio_interval,
    report,
    summarize,
    summarize_speed,
    superiority,
)
from mpm_ros.tools.bench.results import (
    FIELDS,
    GROUP_FIELDS,
    GROUP_RADII,
    RESULT_FIELDS,
    SPEED_FIELDS,
    TASK_FIELDS,
    CsvAppender,
    format_arm_solves,
    format_budget,
    parse_arm_solves,
    read_rows,
    write_csv,
)
from mpm_ros.tools.bench.sweep import (
    Progress,
    SweepStats,
    dask_client,
    diversity,
    engine_version,
    groups,
    machine,
    pending_tasks,
    record,
    run_config,
    run_speed,
    run_sweep,
    run_task,
)

__all__ = [
    'BAR', 'CLOSENESS_WEIGHT', 'FIELDS', 'GROUP_FIELDS', 'GROUP_RADII', 'PRESETS',
    'RESULT_FIELDS', 'SCENARIOS', 'SPEED_FIELDS', 'SPEED_SUMMARY_FIELDS', 'SUMMARY_FIELDS',
    'TASK_FIELDS', 'CsvAppender', 'Preset', 'Progress', 'SweepStats', 'Task', 'auto_goal',
    'build_parser', 'configurations', 'dask_client', 'diversity', 'engine_version',
    'estimate_s', 'format_arm_solves', 'format_budget', 'groups', 'machine', 'main',
    'markdown_tables', 'parse_arm_solves', 'pending_tasks', 'preset_of', 'ratio_interval',
    'read_rows', 'record', 'report', 'run_config', 'run_speed', 'run_sweep', 'run_task',
    'scenario_spec', 'summarize', 'summarize_speed', 'superiority', 'tasks_of', 'write_csv',
]
