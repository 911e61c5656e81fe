"""AirPulse flight graph for ROS 2 distributions (`ros2 launch airpulse_bringup flight.launch.py`).

Arguments:
  board:=sim|esp32        sim starts `sim_board` and points the bridge at it;
                          esp32 uses the real board on `port`.
  port:=URL               board link URL (default: tcp://127.0.0.1:5760 for sim,
                          serial:///dev/ttyUSB0:921600 for esp32).
  channel:=offset|star    the attitude controller's modulation channel.
  profile:=NAME           reference profile (see config/*.yaml, airpulse_controller).
  record:=true|false      start the recorder.
  bag:=DIR                bag directory for the recorder.
  arm:=true|false         arm the controller at its first fresh estimates (default:
                          true on board:=sim, false on board:=esp32, where a person
                          arms by hand as the graph's flight director: `airpulse arm`,
                          and disarms with `airpulse arm --off` or
                          `ros2 service call /arm std_srvs/srv/SetBool "{data: false}"`).
  live:=true|false        start the live view (ground_station: Foxglove WebSocket server
                          on 127.0.0.1; port 8765, or a free one if another graph has it:
                          its log line "Foxglove WebSocket server on ws://..." names it).
  live_port:=N            port the live view tries first (8765).

Shutdown: launch's own (Ctrl-C, SIGTERM, SIGHUP of `ros2 launch`) sends every node SIGINT,
which ends it like `airpulse` does; if the launch process itself dies (SIGKILL), every node
gets SIGHUP from the kernel (the parent-death signal airpulse_ros.run_node sets) and ends too,
so the CPG stops sending and the board's servo watchdog parks the wings.

board:=sim runs the graph on the simulated board's /clock (use_sim_time, config/sim.yaml);
board:=esp32 on the wall clock.

Thin on purpose: the nodes, their parameters (config/sim.yaml, config/esp32.yaml)
and the same graph started by `airpulse sim` are what the tests exercise.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch_ros.actions import Node


def _graph(context, *args, **kwargs):
    board = context.launch_configurations['board']
    if board not in ('sim', 'esp32'):
        raise RuntimeError(f"board:={board!r}: allowed values are 'sim' and 'esp32'")
    channel = context.launch_configurations['channel']
    if channel not in ('offset', 'star'):
        raise RuntimeError(f"channel:={channel!r}: allowed values are 'offset' and 'star'")
    share = get_package_share_directory('airpulse_bringup')
    params = os.path.join(share, 'config', f'{board}.yaml')
    port = context.launch_configurations['port'] or (
        'tcp://127.0.0.1:5760' if board == 'sim' else 'serial:///dev/ttyUSB0:921600')
    arm = context.launch_configurations['arm'].lower() or ('true' if board == 'sim' else 'false')
    if arm not in ('true', 'false'):
        raise RuntimeError(f"arm:={arm!r}: allowed values are 'true' and 'false'")
    controller_params = [params, {'channel': channel, 'auto_arm': arm == 'true'}]
    profile = context.launch_configurations['profile']
    if profile:
        controller_params.append({'profile': profile})

    nodes = []
    if board == 'sim':
        # sim time (config/sim.yaml: every node use_sim_time, the board publishes /clock); no flight
        # director here to unpause the board, so it starts at once and does not pause for arming
        nodes.append(Node(package='airpulse_bridge', executable='sim_board',
                          parameters=[params, {'start_paused': False, 'pause_at_s': -1.0}]))
    nodes += [
        Node(package='airpulse_bridge', executable='board_bridge', parameters=[params, {'port': port}]),
        Node(package='airpulse_estimator', executable='estimator', parameters=[params]),
        Node(package='airpulse_controller', executable='attitude_controller',
             parameters=controller_params),
        Node(package='airpulse_cpg', executable='star_cpg', parameters=[params]),
    ]
    if _true(context.launch_configurations['record']):
        recorder_params = [params]
        if context.launch_configurations['bag']:
            recorder_params.append({'bag': context.launch_configurations['bag']})
        nodes.append(Node(package='airpulse_bringup', executable='recorder', parameters=recorder_params))
    if _true(context.launch_configurations['live']):
        port = context.launch_configurations['live_port']
        if not port.isdigit() or not 0 <= int(port) <= 65535:
            raise RuntimeError(f'live_port:={port!r}: allowed values are 0..65535')
        nodes.append(Node(package='airpulse_bringup', executable='ground_station', output='screen',
                          parameters=[params, {'port': int(port), 'port_fallback': True}]))
    return nodes


def _true(value: str) -> bool:
    return value.lower() in ('true', '1', 'yes')


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument('board', default_value='sim', description='sim | esp32'),
        DeclareLaunchArgument('port', default_value='', description='board link URL'),
        DeclareLaunchArgument('channel', default_value='offset', description='offset | star'),
        DeclareLaunchArgument('profile', default_value='', description='reference profile'),
        DeclareLaunchArgument('record', default_value='true', description='record an MCAP bag'),
        DeclareLaunchArgument('bag', default_value='', description='bag directory'),
        DeclareLaunchArgument('arm', default_value='',
                              description='true | false (default: true on sim, false on esp32)'),
        DeclareLaunchArgument('live', default_value='true',
                              description='start the live view (Foxglove WebSocket server)'),
        DeclareLaunchArgument('live_port', default_value='8765', description='live view port tried first'),
        OpaqueFunction(function=_graph),
    ])
