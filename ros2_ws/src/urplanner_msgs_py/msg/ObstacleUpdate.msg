# One obstacle operation of a live scene update, like one primitive of MoveIt's
# moveit_msgs/CollisionObject. Units: metres, radians.

byte ADD=0
byte MOVE=1
byte REMOVE=2
# Attach the obstacle to the robot's tool frame where the hand is now (the latest
# /joint_states), like MoveIt's AttachedCollisionObject: it leaves the scene and moves with
# the hand, checked as a part of the robot (no primitive or pose needed).
byte ATTACH=3
# Put a held object back among the obstacles where the hand holds it now.
byte DETACH=4

# The obstacle's name (unique in the scene). ADD of an existing name replaces it (as
# MoveIt's ADD); MOVE, REMOVE and ATTACH of an unknown name, DETACH of one the robot does
# not hold, and ADD or ATTACH of a name the robot holds are refused.
string id

# ADD, MOVE, REMOVE, ATTACH or DETACH.
byte operation

# The shape (ADD only): BOX (dimensions x, y, z: full sizes) or CYLINDER (dimensions
# height, radius; it becomes its bounding oriented box 2r x 2r x h about the pose's z).
# Other types are refused. Sizes must be finite and > 0.
shape_msgs/SolidPrimitive primitive

# The obstacle's pose (ADD, MOVE) in the frame of the request's header; unit quaternion.
geometry_msgs/Pose pose
