# CVPF parameters flown by default (duss demo, configs/sitl-*.yaml, configs/field-3.yaml): the
# paper's Table 2 (configs/cvpf.yaml, the code defaults) with the two consensus gains retuned on
# real PX4 v1.16 SIH. Why these values: docs/cvpf.md, "Real PX4: where the formation error comes
# from". In short: the paper's Kp = 1.2 mostly damps (it halves the position loop, crossover
# 0.71 rad/s, phase margin 74 deg); Kp 0.6 with K 1.5 gives crossover 1.21 rad/s at 59 deg on
# PX4's velocity loop, which rejects the 0.04-0.13 Hz wander 1.5-2x better.
alpha: 10.0
beta: 0.1
delta: 150.0
v_limit: 3.0
a_max: 5.0
zoom: 0.6
k_formation: 1.5     # K_ij (Table 2: 0.1)
k_velocity: 0.6      # Kp (Table 2: 1.2)
comm_range: 50.0
potential: s1_repulsive
d_rep: 6.0
r_coll: 3.0
t_look: 1.0
normalise: true
delay_aware: true
max_age: 1.5
