#!/usr/bin/env python3
"""The peer a Baxter user has today, for `tactus bench ros`: a rospy node doing what tactus's
ROS backend does, measured by the same harness in the same run.

  answer DURATION  each /robot/joint_states message is answered at once, in its callback, by a
                   left-arm JointCommand holding the measured position (as a rospy controller
                   reacting to the robot would)
  flood DURATION   JointCommands published as fast as rospy can, for DURATION seconds

The JointCommand class is generated at run time (genpy.dynamic) from the definition given on
stdin, the same .msg text tactus's Rust types are generated from. Prints one JSON line."""

import json
import sys
import time

import genpy.dynamic
import rospy
from sensor_msgs.msg import JointState

JOINTS = ["left_" + j for j in ("s0", "s1", "e0", "e1", "w0", "w1", "w2")]


def main():
    mode, duration = sys.argv[1], float(sys.argv[2])
    JointCommand = genpy.dynamic.generate_dynamic("baxter_core_msgs/JointCommand",
                                                  sys.stdin.read())["baxter_core_msgs/JointCommand"]
    rospy.init_node("rospy_peer", disable_signals=True)
    pub = rospy.Publisher("/robot/limb/left/joint_command", JointCommand, tcp_nodelay=True,
                          queue_size=1)
    received = [0]
    if mode == "answer":
        def on_state(msg):
            received[0] += 1
            q = dict(zip(msg.name, msg.position))
            pub.publish(JointCommand(mode=1, command=[q[n] for n in JOINTS], names=JOINTS))
        sub = rospy.Subscriber("/robot/joint_states", JointState, on_state, tcp_nodelay=True)
        print(json.dumps({"ready": True}), flush=True)
        time.sleep(duration)
        sub.unregister()  # no callback publishing while rospy shuts down
        print(json.dumps({"states_received": received[0]}), flush=True)
    else:
        while pub.get_num_connections() == 0:
            time.sleep(0.01)
        print(json.dumps({"ready": True}), flush=True)
        msg = JointCommand(mode=1, command=[0.0] * 7, names=JOINTS)  # matches no state
        sent = 0
        end = time.monotonic() + duration
        while time.monotonic() < end:
            pub.publish(msg)
            sent += 1
        print(json.dumps({"published": sent}), flush=True)


if __name__ == "__main__":
    main()
