"""The `cmd_wheel_effort` convention (interfaces.md): a sensor_msgs/JointState whose names select the
wheels, effort in N·m. Duck-typed on `name` and `effort`, so it reads rclpy messages and decoded bag
messages alike."""
from __future__ import annotations

WHEEL_JOINTS = ('left_wheel_joint', 'right_wheel_joint')


def wheel_torques_from_command(msg) -> tuple[float, float]:
    """(left, right) effort of a cmd_wheel_effort message; without names the order is (left, right)."""
    names = list(msg.name)
    if names:
        try:
            index = [names.index(joint) for joint in WHEEL_JOINTS]
        except ValueError:
            raise ValueError(f'cmd_wheel_effort names {names} lack {list(WHEEL_JOINTS)}') from None
    else:
        index = [0, 1]
    if len(msg.effort) <= max(index):
        raise ValueError(f'cmd_wheel_effort has {len(msg.effort)} efforts, needs {len(WHEEL_JOINTS)}')
    return float(msg.effort[index[0]]), float(msg.effort[index[1]])
