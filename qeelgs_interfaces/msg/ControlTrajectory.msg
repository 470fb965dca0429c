# A piecewise-constant input sequence and the quantities it was planned for.

std_msgs/Header header  # stamp = planning time; frame_id = the frame_id parameter
string mode             # "zoh" or "discrete"
float64 sample_time     # hold time dt of each row [s]
uint32 steps            # number of rows (steps = horizon / sample_time)
uint32 input_dim        # number of inputs m (columns)
float64[] u             # inputs, row-major steps x input_dim; row k holds on [k*dt, (k+1)*dt)
float64 energy          # control energy of this sequence (same metric as e_min)
float64 e_min           # closed-form minimum energy of the same metric
float64 p0              # probability of the event without control
float64 q0              # 1 - p0
float64 p1              # probability of the event reached with this input
float64 q1              # 1 - p1
float64 r2              # R_T^2 = w^T Wc w / w^T V w at the horizon
float64 shift           # terminal mean shift of w^T x(T) produced by u
float64 target_shift    # terminal mean shift the plan was asked for, z_gap sqrt(w^T V w)
float64 horizon         # horizon T [s]
float64[] w             # weight vector (length n) of the scalar w^T x
float64 threshold       # event threshold a of {w^T x(T) >= a}
float64 rel_error_estimate  # estimated relative error of e_min (and of the commands)
