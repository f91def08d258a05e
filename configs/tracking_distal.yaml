# Distal-tip tracker (dkpos.tracking.association.DistalTrackerConfig); pixels of 640x480, one frame per step.
# None of these is in the paper (its filter takes the largest blob's centroid); all measured or chosen on the
# calibration scenes dkpos.sim.sample_scenes(16, seed=101), never on the evaluation scenes (seed 0).
tip_radius: 16.0              # blob tip: blob pixels within this of its point farthest from the base (gripper ~13 px)
along_offset: -2.1            # calibrate(): median EEC - tip along the base->tip direction (px)
across_offset: 2.5            # calibrate(): same, across it (px)
num_particles: 100            # paper: M = 100
process_noise_var: 1.0        # constant-velocity model, position noise (px^2)
velocity_noise_var: 0.5       # velocity random walk (px^2/frame^2)
measurement_noise_var: 16.0   # the tip's scatter about the EEC (1.4826 MAD 4.2 / 3.7 px)
gate: 4.0                     # innovation gate, predictive standard deviations
switch_after: 9               # coast at most this many frames while the distal tip is elsewhere, then re-draw on it
distal_margin: 15.0           # ... or at once when the distal tip is this much farther from the base (px)
max_blobs: 8                  # candidate blobs per frame
