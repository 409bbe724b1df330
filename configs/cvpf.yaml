# CVPF parameters (cvpf.CvpfParams). Table 2 of the paper plus the working potential.
# Every key is validated: unknown keys, negative gains and zoom < v_limit/a_max are refused.
alpha: 10.0          # potential weight
beta: 0.1            # S1 regulariser (printed form: repulsion weight)
delta: 150.0         # S1 repulsion weight "s1" (printed form: offset)
v_limit: 3.0         # m/s
a_max: 5.0           # m/s^2
zoom: 0.6            # s, eq. 11 time constant, >= v_limit / a_max
k_formation: 0.1     # K_ij
k_velocity: 1.2      # Kp
comm_range: 50.0     # m, R: neighbours closer than this
potential: s1_repulsive   # printed | s1 | s1_tied | s1_repulsive
d_rep: 6.0           # m, repulsion radius (<= 0.8 x smallest formation edge)
r_coll: 3.0          # m, collision distance for scoring
t_look: 1.0          # s, look-ahead of the S1 potentials on closing courses
normalise: true      # consensus sums / |N_i|  (false: the paper's summed form)
delay_aware: true    # extrapolate neighbour messages to now (false: the paper's behaviour)
max_age: 1.5         # s, older neighbour states are dropped
