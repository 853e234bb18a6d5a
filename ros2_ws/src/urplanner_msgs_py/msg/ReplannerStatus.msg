# The replanner's state, published (latched) whenever it changes.

# Stamp = time of the change.
std_msgs/Header header

# What the replanner does.
string NO_STATE=no_state
string NO_GOAL=no_goal
string PLANNING=planning
string TRACKING=tracking
string HOLD=hold
string STALE=stale
# One of the constants above.
string status

# Why (e.g. the planner's error for HOLD, the state age for STALE); may be empty.
string message

# Age of the latest joint state when the status changed, in s (-1 = none yet).
float64 state_age

# Whether a goal has arrived.
bool has_goal
