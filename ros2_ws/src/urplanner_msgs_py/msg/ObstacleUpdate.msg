# One obstacle operation of a live scene update, like one primitive of MoveIt's
# moveit_msgs/CollisionObject. Units: metres, radians.

byte ADD=0
byte MOVE=1
byte REMOVE=2

# The obstacle's name (unique in the scene). ADD of an existing name replaces it (as
# MoveIt's ADD); MOVE and REMOVE of an unknown name are refused.
string id

# ADD, MOVE or REMOVE.
byte operation

# The shape (ADD only): BOX (dimensions x, y, z: full sizes) or CYLINDER (dimensions
# height, radius; it becomes its bounding oriented box 2r x 2r x h about the pose's z).
# Other types are refused. Sizes must be finite and > 0.
shape_msgs/SolidPrimitive primitive

# The obstacle's pose (ADD, MOVE) in the frame of the request's header; unit quaternion.
geometry_msgs/Pose pose
