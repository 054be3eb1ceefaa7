# One parallel-jaw grasp found by skelgrasp.
# pose: the gripper frame (x = closing direction, z = approach, towards the object) at the
# grasp point on the object's top surface, in the frame of the depth image's header.
geometry_msgs/PoseStamped pose
# Finger opening the grasp needs, metres.
float64 opening_m
# How far past pose.position along the approach the fingertips may go, metres.
float64 grasp_depth_m
# 1 / (1 + distance to the object's centroid in pixels): the paper's selection rule.
float64 score
# Grasp centre in the image (column, row) and closing angle from +u towards +v.
float64 u_px
float64 v_px
float64 angle_rad
int32 object_id
# A finger goes down into space the camera did not see (an occlusion shadow taken for
# the support, or pixels without depth): an object wholly hidden there would stop it.
bool relies_on_unseen
