# Parameters of the posture_suggester node (mpm_node), every one at its default.
#   ros2 run mpm_ros mpm_node --ros-args --params-file config/suggester.yaml
# Installed to share/mpm_ros/config/. Copy it, change what you need, pass the copy; `-p name:=value`
# after it wins. Ranges, choices and full descriptions: docs/ros_node.md, or
# `ros2 param describe /posture_suggester <name>`. test/test_workspace.py checks that every declared
# parameter is here with its default. The key matches the node in any namespace.
/**/posture_suggester:
  ros__parameters:
    # Robot config (TOML beside its URDF); default: the shipped WAREC-1, an absolute path that
    # depends on where the package is installed, so it is left unset here:
    # robot_config: <prefix>/share/mpm_ros/urdf/warec1.toml
    # URDF overriding the config's; empty: the config's.
    urdf_path: ''
    # Take the URDF from the robot_description topic instead (read at start-up only).
    use_robot_description: false
    # Search strategy: mpm (Max-σ-Min), nominal, uniform or auto (starts shared by yield).
    strategy: mpm
    # Wall-clock budget of each ~/suggest_postures request, s, in [0.1, 600].
    time_budget: 2.0
    # Stop after this many distinct feasible postures; 0: no cap.
    max_postures: 0
    # Perturbation standard deviation, degrees; 0: the strategy's own (5 mpm, 20 nominal).
    sigma_deg: 0.0
    # Seed of the start sequence; -1: a fresh one per request.
    seed: -1
    # Processes solving, the node included; 0: every core.
    workers: 1
    # Cost mode: contact (soles that can hold their wrenches), unconstrained-wrench, gravity.
    cost: contact
    # Weight w of the closeness term w Σ (q_i − q_nom,i)², (N·m)² per rad²; 0: off.
    nominal_weight: 0.0
    # Largest change of any joint from its nominal angle, degrees; 0: the joint limits only.
    max_deviation_deg: 0.0
    # Local solver: sqp (the project's, certified stopping test) or slsqp (scipy's reference).
    local_solver: sqp
    # Distance kept from obstacles and between links, m.
    collision_margin: 0.01
    # Distance the COM's ground projection keeps inside the support polygon, m.
    com_margin: 0.02
    # Check robot-robot collision pairs.
    self_collision: true
    # What a centre on ~/explore_from ("more like this") does: local, its neighbours whatever
    # the strategy (the centre itself left out, the nearest others suggested); strategy, the
    # strategy run from it.
    explore_mode: local
    # Postures on ~/suggestions (k), chosen cheap and far apart, in [1, 50].
    suggestions: 8
    # Suggestions cost at most this times the best (plus 5 % of the nominal's cost).
    suggestion_cost_factor: 2.0
    # Frame of the obstacles and of the published poses.
    world_frame: world
    # Distance along world y between the ghost robots of ~/posture_markers, m; 0: own poses.
    marker_spacing: 1.5
    # Ghost robots drawn on ~/posture_markers, cheapest first; 0: only the status line.
    marker_postures: 10
