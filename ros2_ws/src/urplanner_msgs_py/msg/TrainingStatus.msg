# Progress of a policy training run, published once per finished episode.
# Units are SI: metres, radians, seconds.

# Stamp = time the episode finished.
std_msgs/Header header

# Identifier of the training run.
string run_id

# Learning algorithm, e.g. "td3", "ddpg".
string algorithm

# Name of the training scene.
string scene

# Index of the finished episode (0-based) and the planned number of episodes.
uint32 episode
uint32 total_episodes

# Environment steps taken so far in the run.
uint32 steps

# Undiscounted return of the finished episode.
float64 episode_reward

# Whether the finished episode reached the goal within tolerance.
bool success

# Success rate over the recent episodes window, in [0, 1].
float64 rolling_success_rate

# Final tool position error, in m, and orientation error, in rad, of the episode.
float64 position_error
float64 orientation_error

# Number of collision events in the episode.
uint32 collisions

# Latest critic and actor losses.
float64 critic_loss
float64 actor_loss

# Estimated time to completion of the run, in s.
float64 eta

# Wall-clock time since the run started, in s.
float64 elapsed
