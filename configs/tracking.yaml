# End-effector particle filter (dkpos.tracking.ParticleFilterConfig); pixels, one frame per step.
num_particles: 100            # paper, "End-effector state estimation": M = 100
process_noise_var: 10.0       # paper: process noise covariance 10 (px^2)
measurement_noise_var: 1.0    # paper: measurement noise covariance 1 (px^2)
motion_model: position        # paper: the state is the EEC position (random walk); or position_velocity
velocity_noise_var: 1.0       # not in the paper: velocity random walk of position_velocity (px^2/frame^2)
init_position_var: 10.0       # not in the paper: initial cloud around the first observation (Figure 9a)
init_velocity_var: 4.0        # not in the paper: initial velocity spread of position_velocity (px^2/frame^2)
resampling: systematic        # systematic | stratified | multinomial | residual | soft | ot
resample_threshold: 0.5       # resample when ESS < threshold * M
soft_alpha: 0.5               # Karkus et al. 2018 soft resampling mixture
soft_method: systematic       # sampler used inside soft resampling
ot_epsilon: 0.5               # Corenflos et al. 2021 entropic regularisation (cost scaled to the cloud spread)
ot_iterations: 50             # Sinkhorn iterations
gate: null                    # not in the paper: ignore observations more than gate predictive sd from the cloud (null: never)
reinit_after: 3               # not in the paper: re-draw the cloud after this many gated observations in a row
learnable_noise: false        # noise variances as nn.Parameters
prior_position: [319.5, 239.5]  # estimate before the first observation (Kinect 640x480 centre)
