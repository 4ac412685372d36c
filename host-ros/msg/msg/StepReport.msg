# The monitor's verdict for one control step (docs/design.md sections 2 and 3).
# header.stamp and header.frame_id are those of the step's LatentFrame.

# Detector states.
uint8 STATE_WARMUP=0
uint8 STATE_NORMAL=1
uint8 STATE_ALERT=2

# Events.
uint8 EVENT_NONE=0
uint8 EVENT_INTERRUPT=1
uint8 EVENT_RECOVERED=2

# Why score is NaN (SCORE_DEFINED when it is not).
uint8 SCORE_DEFINED=0
uint8 SCORE_BEFORE_LAG=1
uint8 SCORE_ZERO_NORM=2
uint8 SCORE_NOT_FINITE=3
uint8 SCORE_EXTERNAL=4
# Both |Z_t - Z_{t-k}| and |dZ_hat| are below the detector's motion_floor (docs/design.md section 2).
uint8 SCORE_STILL=5

std_msgs/Header header

# E_t = 1 - cos(dZ_hat, Z_t - Z_{t-k}) in [0, 2]; NaN when undefined (see score_status).
float64 score
# The smoothed score e_t; NaN before the first defined score.
float64 smoothed
# The trigger threshold T_on.
float64 t_on
# The release threshold T_off (never above t_on).
float64 t_off
# The over-counter c after the step.
uint32 counter
# One of the STATE_* constants.
uint8 state
# One of the EVENT_* constants.
uint8 event
# The step index t since the monitor started (0 for the first paired step).
uint64 step
# One of the SCORE_* constants.
uint8 score_status
