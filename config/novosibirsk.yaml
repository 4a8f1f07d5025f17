# The radar network of the Novosibirsk zone (Bedin's paper): four surveillance radars.
#
# One file for every program: the bias_estimator and accuracy_server nodes
# (ros2 run radar_bias_ros bias_estimator --ros-args --params-file config/novosibirsk.yaml)
# and the command line (radar-bias estimate BAG --config config/novosibirsk.yaml).
#
# Plane Π: local tangent plane, x east, y north, metres. Azimuths are radians clockwise
# from grid north (+y). Sites below are the paper's (0, 0), (1, -2), (225, 33) and
# (25, 380) km relative to the first radar.
#
# Radar ids (readable, used in messages, logs and output; the order of radar_ids is the
# order of every per-radar array, e.g. BiasEstimate.azimuth_bias):
#   TOLMACHEVO_1  airport radar 1 at the origin of Π
#   TOLMACHEVO_2  airport radar 2, 2.2 km from the first (a co-located pair, as in the paper)
#   EAST_225      en-route radar 225 km east, 33 km north
#   NORTH_380     en-route radar 25 km east, 380 km north
# The ids are our own labels for the paper's four sites, not official station names.

/**:
  ros__parameters:
    # Radars of the network, in the order used by every per-radar array. Every id listed
    # here must be defined under `radars`, and nothing else may be.
    radar_ids: ["TOLMACHEVO_1", "TOLMACHEVO_2", "EAST_225", "NORTH_380"]

    # Per-radar parameters. A site is either x/y in plane Π [m], or latitude/longitude
    # [deg] + altitude [m] (WGS-84) together with a top-level `origin: {latitude, longitude}`
    # (the tangent point of Π); geodetic sites are projected with pymap3d (see io/config.py
    # for the projection error). Optional: max_range [m] (instrumented range, used by the
    # simulator; default unlimited) and sac/sic (the ASTERIX data source of this radar).
    radars:
      TOLMACHEVO_1:
        x: 0.0                  # site east in plane Π [m]
        y: 0.0                  # site north in plane Π [m]
        sigma_range: 70.0       # σ_r: random range error, standard deviation [m] (paper: 70 m)
        sigma_azimuth: 0.0014   # σ_φ: random azimuth error, standard deviation [rad] (paper: 0.0014 rad ≈ 0.08°)
        rotation_period: 5.0    # antenna period [s]; ASSUMED 5 s for an airport radar (typical 4-6 s)
        plots_per_segment: 20   # N_k: plots per straight segment assumed by the accuracy map (paper: 20)
      TOLMACHEVO_2:
        x: 1000.0               # [m]
        y: -2000.0              # [m]
        sigma_range: 70.0       # [m]
        sigma_azimuth: 0.0014   # [rad]
        rotation_period: 5.0    # [s]; ASSUMED airport radar
        plots_per_segment: 20
      EAST_225:
        x: 225000.0             # [m]
        y: 33000.0              # [m]
        sigma_range: 70.0       # [m]
        sigma_azimuth: 0.0014   # [rad]
        rotation_period: 10.0   # [s]; ASSUMED 10 s for an en-route radar
        plots_per_segment: 20
      NORTH_380:
        x: 25000.0              # [m]
        y: 380000.0             # [m]
        sigma_range: 70.0       # [m]
        sigma_azimuth: 0.0014   # [rad]
        rotation_period: 10.0   # [s]; ASSUMED en-route radar
        plots_per_segment: 20

# ---------------------------------------------------------------------------------------
# Node sections. Keys here apply to that node only and override `/**` above.
# PLACEHOLDERS: the node authors / the lead fill in the real keys, defaults and comments.
# ---------------------------------------------------------------------------------------

# /**/bias_estimator:
#   ros__parameters:
#     # PLACEHOLDER (lead): topics with radar_bias_msgs/msg/RadarPlotArray to subscribe to.
#     plot_topics: ["radar_plots"]
#     # PLACEHOLDER (lead): sliding window length [s], straight-segment limits
#     # (minimum plots, maximum turn rate), publish period [s], ...

# /**/accuracy_server:
#   ros__parameters:
#     # PLACEHOLDER (lead): default grid for the accuracy map, bounds in plane Π [m] and
#     # cell size [m], ...

# /**/synthetic_radars:
#   ros__parameters:
#     # PLACEHOLDER (lead): true biases λ_k [rad] to simulate, traffic (number of aircraft,
#     # speed [m/s]), random seed, output topic, ...
