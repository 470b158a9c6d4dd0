# Parameters of the posture_operator node (mpm-operator, the operator's web page), every one at
# its default; all are read at start-up.
#   ros2 run mpm_ros mpm-operator --ros-args --params-file config/operator.yaml
# Installed to share/mpm_ros/config/. test/test_workspace.py checks that every declared parameter
# is here with its default. The key matches the node in any namespace.
/**/posture_operator:
  ros__parameters:
    # Full name of the posture_suggester node whose outputs are shown.
    suggester: /posture_suggester
    # Address the page listens on: 127.0.0.1 this machine only, 0.0.0.0 every interface
    # (then every request needs the token).
    host: 127.0.0.1
    # What every request to the page must carry (the URL's ?token=...); empty: none on
    # 127.0.0.1 / ::1 / localhost, one generated (and printed with the URL) on any other host.
    token: ''
    # Port of the page; taken: the next free one; 0: any free port (see ~/url).
    port: 8080
    # The suggester's robot_config (the URDF drawn); default: the shipped WAREC-1, an absolute
    # path that depends on where the package is installed, so it is left unset here:
    # robot_config: <prefix>/share/mpm_ros/urdf/warec1.toml
    # URDF overriding the config's (the suggester's urdf_path); empty: the config's.
    urdf_path: ''
    # The robots cast shadows in the 3D view; false for a browser that draws in software
    # (headless Chromium: SwiftShader spends seconds a frame on them).
    shadows: true
