"""wmr_common.polled_subscription on a real rclpy graph: messages are taken only when asked for, in order,
with the time they arrived (not the time they were taken) on the caller's clock; the executor never runs
anything for them; the topic resolves and counts as a subscriber; and the controller uses it on the timer
only (docs/controller.md, "Inputs")."""
import time

import pytest
from nav_msgs.msg import Odometry
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from support import ros_executor, spin_until

from wmr_common.cdr_messages import odometry_from_cdr
from wmr_common.polled_subscription import PolledSubscription
from wmr_common.ros_time import stamp_from_ns
from wmr_control.controller_node import ControllerNode

pytestmark = pytest.mark.integration


def odometry(stamp_ns: int) -> Odometry:
    msg = Odometry()
    msg.header.stamp = stamp_from_ns(stamp_ns)
    msg.header.frame_id = 'odom'      # the controller's world_frame: odometry in another frame is refused
    return msg


def test_messages_are_taken_in_order_with_their_arrival_and_no_callback_runs():
    with ros_executor() as executor:
        import rclpy
        node = rclpy.create_node('polling', namespace='/robot1', context=executor.context,
                                 cli_args=['--ros-args', '-r', 'odom:=odometry/filtered'])
        executor.add_node(node)
        polled = PolledSubscription(node, Odometry, 'odom', QoSProfile(depth=10))
        assert polled.topic_name == '/robot1/odometry/filtered'   # namespace and remapping as create_subscription
        assert list(node.subscriptions) == []                      # nothing for the executor to wait on
        seen = []   # a normal subscription on the same topic tells when the messages are in this process
        node.create_subscription(Odometry, 'odom', seen.append, QoSProfile(depth=10))
        publisher = node.create_publisher(Odometry, 'odom', QoSProfile(depth=10))
        assert spin_until(executor, lambda: publisher.get_subscription_count() == 2)
        assert node.count_subscribers('odometry/filtered') == 2
        assert polled.take_all(time.time_ns) == []
        sent_ns = time.time_ns()
        for k in range(3):
            publisher.publish(odometry(k + 1))
        assert spin_until(executor, lambda: len(seen) == 3)
        time.sleep(0.2)   # the messages wait in the reader's queue
        slept_ns = time.time_ns()
        taken = polled.take_all(time.time_ns)
        assert [odometry_from_cdr(data).stamp_ns for data, _ in taken] == [1, 2, 3]
        for _, arrival_ns in taken:
            assert sent_ns <= arrival_ns <= slept_ns - 200_000_000   # when it arrived, not when it was taken
        assert polled.take_all(time.time_ns) == []
        # on another clock (sim time 1000 s): the same wait before the caller's now
        publisher.publish(odometry(4))
        assert spin_until(executor, lambda: len(seen) == 4)
        time.sleep(0.1)
        [(_, arrival_ns)] = polled.take_all(lambda: 1_000 * 10**9)
        assert 1_000 * 10**9 - (time.time_ns() - sent_ns) <= arrival_ns <= 1_000 * 10**9 - 100_000_000
        # a stall between the reception stamp's reading and the caller's clock makes the arrival later, never earlier
        sent_ns = time.time_ns()
        publisher.publish(odometry(5))
        assert spin_until(executor, lambda: len(seen) == 5)

        def stalling_clock():
            time.sleep(0.1)
            return time.time_ns()
        [(_, arrival_ns)] = polled.take_all(stalling_clock)
        assert arrival_ns >= sent_ns
        polled.destroy()
        assert spin_until(executor, lambda: publisher.get_subscription_count() == 1)


@pytest.mark.parametrize('trigger, poll_inputs, polled', [('timer', True, True), ('timer', False, False),
                                                         ('odom', True, False)])
def test_the_controller_polls_its_inputs_on_the_timer_only(trigger, poll_inputs, polled):
    with ros_executor() as executor:
        controller = ControllerNode(context=executor.context, parameter_overrides=[
            Parameter('trigger', value=trigger), Parameter('use_imu', value=True),
            Parameter('poll_inputs', value=poll_inputs)])
        executor.add_node(controller)
        in_executor = {s.topic_name for s in controller.subscriptions}
        assert ({'/odom', '/imu/data'} & in_executor) == (set() if polled else {'/odom', '/imu/data'})
        assert sorted(s.topic_name for s, _ in controller._polled_inputs) == (['/imu/data', '/odom'] if polled else [])
        assert controller.count_subscribers('odom') == 1 and controller.count_subscribers('imu/data') == 1


def test_the_timer_controller_dates_a_queued_odometry_by_its_arrival():
    """A message taken at the step counts from when it arrived: one stamped ahead of its arrival by more than
    the tolerance is refused although it is behind the clock when the step takes it."""
    with ros_executor() as executor:
        import rclpy
        controller = ControllerNode(context=executor.context, parameter_overrides=[
            Parameter('trigger', value='timer'), Parameter('future_stamp_tolerance_s', value=0.2)])
        source = rclpy.create_node('source', context=executor.context)
        publisher = source.create_publisher(Odometry, 'odom', qos_profile_sensor_data)
        seen = []
        source.create_subscription(Odometry, 'odom', seen.append, qos_profile_sensor_data)
        executor.add_node(source)   # not the controller: its steps are run here, one by one
        assert spin_until(executor, lambda: publisher.get_subscription_count() == 2)

        def step_after(stamp_ns):
            publisher.publish(odometry(stamp_ns))
            assert spin_until(executor, lambda: len(seen) == 1)
            seen.clear()
            while time.time_ns() < stamp_ns + 100_000_000:   # the step comes when the stamp is 0.1 s behind
                time.sleep(0.01)
            controller._on_timer()

        step_after(time.time_ns() + 300_000_000)   # 0.3 s ahead when it arrived
        assert controller.supervisor.refused_future_stamps == 1
        stamp_ns = time.time_ns()
        step_after(stamp_ns)
        assert controller.supervisor.refused_future_stamps == 1
        assert controller.supervisor._odom_t == pytest.approx(stamp_ns * 1e-9, abs=1e-6)   # taken in
