# sim.camera preset: the Azure Kinect's depth noise as measured on a real recording, and its
# hexagonal NFOV mask (docs/record.md, "The simulator's noise against real data").
# Measured with: palletrack replay ../shared/data/real/k4a_recording.mkv  (its "fit:" line)
# Use: palletrack simulate paper-sim-1 --config src/palletrack/configs/k4a-noise.yaml
sim:
  camera:
    noise_sigma_m: 0.0            # depth noise sigma = 0.85 mm per metre of depth
    noise_sigma_fraction: 0.00085
    nfov_mask: true
