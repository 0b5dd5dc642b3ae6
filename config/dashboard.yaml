# Defaults of the dashboard node (private parameters).
rate: 5.0                       # frames per second on bla/dashboard (sensor_msgs/Image, bgr8)
width: 960
height: 540
channels: ["C3", "Cz", "C4"]    # EEG traces and mu/beta band powers, by label
seconds: 5.0                    # span of the scrolling traces
frame_id: ""
