"""Checks osvp's CDR bytes against rosbags, an independent implementation of ROS 2's CDR
serialisation that ships the ROS 2 message definitions of each distribution.

Input (argv[1]): a JSON list of cases {"distribution", "type", "value", "hex"}: a message
value (field names as in ROS) and the bytes osvp encoded for it. For each case rosbags builds
the message from the value with the distribution's definitions, serialises it, and decodes
osvp's bytes. Output (argv[2]): a JSON list of {"ok", "theirs", "error"}: ok when rosbags'
bytes equal osvp's and rosbags decodes osvp's bytes back to bytes equal to them; theirs the
hex of rosbags' bytes (osvp then decodes those).

control_msgs is not in rosbags' stores: its definitions below are those of control_msgs'
humble (4.x), jazzy (5.x) and master (6.x, for rolling; its other types from the kilted store,
identical for these messages) branches, with the wrapper types that
rosidl generates for an action.
"""

import json
import sys

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.base import Nodetype

STORES = {"humble": Stores.ROS2_HUMBLE, "jazzy": Stores.ROS2_JAZZY, "rolling": Stores.ROS2_KILTED}

JOINT_TOLERANCE = """string name
float64 position
float64 velocity
float64 acceleration
"""

JOINT_COMPONENT_TOLERANCE = """string joint_name
uint16 component
float64 position
float64 velocity
float64 acceleration
"""

GOAL = """trajectory_msgs/JointTrajectory trajectory
trajectory_msgs/MultiDOFJointTrajectory multi_dof_trajectory
control_msgs/JointTolerance[] path_tolerance
control_msgs/JointComponentTolerance[] component_path_tolerance
control_msgs/JointTolerance[] goal_tolerance
control_msgs/JointComponentTolerance[] component_goal_tolerance
builtin_interfaces/Duration goal_time_tolerance
"""

RESULT = """int32 error_code
string error_string
"""

FEEDBACK_HUMBLE = """std_msgs/Header header
string[] joint_names
trajectory_msgs/JointTrajectoryPoint desired
trajectory_msgs/JointTrajectoryPoint actual
trajectory_msgs/JointTrajectoryPoint error
string[] multi_dof_joint_names
trajectory_msgs/MultiDOFJointTrajectoryPoint multi_dof_desired
trajectory_msgs/MultiDOFJointTrajectoryPoint multi_dof_actual
trajectory_msgs/MultiDOFJointTrajectoryPoint multi_dof_error
"""

FEEDBACK_ROLLING = """std_msgs/Header header
string[] joint_names
trajectory_msgs/JointTrajectoryPoint desired
trajectory_msgs/JointTrajectoryPoint actual
trajectory_msgs/JointTrajectoryPoint error
int32 index
string[] multi_dof_joint_names
trajectory_msgs/MultiDOFJointTrajectoryPoint multi_dof_desired
trajectory_msgs/MultiDOFJointTrajectoryPoint multi_dof_actual
trajectory_msgs/MultiDOFJointTrajectoryPoint multi_dof_error
int32 multi_dof_index
"""

A = "control_msgs/action/FollowJointTrajectory"


def typestore(distribution):
    store = get_typestore(STORES[distribution])
    feedback = FEEDBACK_ROLLING if distribution == "rolling" else FEEDBACK_HUMBLE
    definitions = [
        (JOINT_TOLERANCE, "control_msgs/msg/JointTolerance"),
        (JOINT_COMPONENT_TOLERANCE, "control_msgs/msg/JointComponentTolerance"),
        (GOAL, A + "_Goal"),
        (RESULT, A + "_Result"),
        (feedback, A + "_Feedback"),
        ("unique_identifier_msgs/UUID goal_id\n" + A + "_Goal goal\n", A + "_SendGoal_Request"),
        ("bool accepted\nbuiltin_interfaces/Time stamp\n", A + "_SendGoal_Response"),
        ("unique_identifier_msgs/UUID goal_id\n", A + "_GetResult_Request"),
        ("int8 status\n" + A + "_Result result\n", A + "_GetResult_Response"),
        ("unique_identifier_msgs/UUID goal_id\n" + A + "_Feedback feedback\n", A + "_FeedbackMessage"),
        ("action_msgs/GoalInfo goal_info\n", "action_msgs/srv/CancelGoal_Request"),
        ("int8 return_code\naction_msgs/GoalInfo[] goals_canceling\n", "action_msgs/srv/CancelGoal_Response"),
    ]
    types = {}
    for text, name in definitions:
        # One type per definition, under the name given (rosbags reads a `srv/` name as a
        # package path and would register `action_msgs/srv/msg/...`).
        (definition,) = get_types_from_msg(text, name).values()
        types[name] = definition
    store.register(types)
    return store


NUMPY = {
    "bool": np.bool_, "int8": np.int8, "uint8": np.uint8, "byte": np.uint8, "char": np.uint8,
    "int16": np.int16, "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32,
    "int64": np.int64, "uint64": np.uint64, "float32": np.float32, "float64": np.float64,
}


def build(store, typename, value):
    """The rosbags message of a JSON value, by the store's field definitions."""
    cls = store.types[typename]
    _, fields = store.fielddefs[typename]
    args = {}
    for name, (kind, desc) in fields:
        v = value[name]
        if kind == Nodetype.BASE:
            args[name] = v
        elif kind == Nodetype.NAME:
            args[name] = build(store, desc, v)
        else:
            (inner_kind, inner), _size = desc
            if inner_kind == Nodetype.NAME:
                args[name] = [build(store, inner, x) for x in v]
            elif inner[0] == "string":
                args[name] = list(v)
            else:
                args[name] = np.array(v, dtype=NUMPY[inner[0]])
    return cls(**args)


def main():
    cases = json.load(open(sys.argv[1]))
    stores = {}
    out = []
    for case in cases:
        try:
            d = case["distribution"]
            store = stores.setdefault(d, typestore(d))
            ours = bytes.fromhex(case["hex"])
            msg = build(store, case["type"], case["value"])
            theirs = bytes(store.serialize_cdr(msg, case["type"]))
            back = bytes(store.serialize_cdr(store.deserialize_cdr(ours, case["type"]), case["type"]))
            ok = theirs == ours and back == ours
            error = "" if ok else "bytes differ" if theirs != ours else "rosbags' decoding of osvp's bytes differs"
            out.append({"ok": ok, "theirs": theirs.hex(), "error": error})
        except Exception as e:  # a failing case is reported, the others still run
            out.append({"ok": False, "theirs": "", "error": f"{type(e).__name__}: {e}"})
    json.dump(out, open(sys.argv[2], "w"))


if __name__ == "__main__":
    main()
