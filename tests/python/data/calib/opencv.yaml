%YAML:1.0
---
calibration_time: "Mon 03 Mar 2025 10:12:45 CET"
nr_of_frames: 25
image_width: 640
image_height: 480
board_width: 9
board_height: 6
square_size: 2.5000000000000000e+01
flags: 0
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 5.2316486640390681e+02, 0., 3.1876271789484403e+02, 0.,
       5.2489903427231402e+02, 2.4211337193117012e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ -2.8461049035893345e-01, 1.0371513215542163e-01,
       1.2055405457004547e-03, -3.9052146193427163e-04,
       -1.6804123441137431e-02 ]
avg_reprojection_error: 2.1547355294528447e-01
