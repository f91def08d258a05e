# Vision stage (dkpos.vision.config.VisionConfig). Paper values are the defaults.
motion:
  threshold: 0.0118        # paper, "Experiments": binary threshold T = 0.0118 on [0,1] grey (~3/255)
  median_ksize: 3          # paper: median filtering (window size not stated)
  morph_ksize: 3           # paper: erosion and dilation (element not stated)
  morphology: [open, close]  # paper: erosion and dilation "to remove holes"
  temperature: null        # null = hard masks; a float = differentiable masks
segment:
  median_ksize: 3
  morph_ksize: 3
  morphology: [open]
  canny_low: 50.0          # 8-bit Sobel units (not stated in the paper)
  canny_high: 150.0
  l2_gradient: false
  fusion_alpha: 0.5        # paper: weighted fusion of the image and its Canny edges (weights not stated)
  fusion_beta: 0.5
  threshold: otsu          # otsu | fixed | adaptive (paper: "threshold segmentation")
  fixed_threshold: 127.0
  adaptive_block: 11
  adaptive_c: 2.0
  invert: false
  largest: true
  temperature: null
centroid_polarity: auto    # TC weights: auto | bright | dark
