# The radar network of the Novosibirsk zone (Bedin's paper): four surveillance radars.
#
# One file for every program: the nodes
#   .venv/bin/bias_estimator --ros-args --params-file config/novosibirsk.yaml [-p window_length:=600.0]
#   (or `ros2 run radar_bias_ros bias_estimator --ros-args ...` where ros2cli is installed)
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

    # -------------------------------------------------------------------------------------
    # Node parameters. They stand in `/**` too, so that `-p name:=value` given after
    # --params-file overrides them (ROS 2 lets a `/**/<node>` section outrank `-p`); each
    # node reads only the keys it declares. A second --params-file with a `/**/<node>`
    # section also overrides them, per node.
    # -------------------------------------------------------------------------------------

    # ---- bias_estimator ------------------------------------------------------------------
    # RadarPlotArray topics to subscribe to (reliable, keep_last 1000). Plots carry their
    # radar_id, so one topic for all radars is fine; list several for per-radar feeds.
    plot_topics: ["radar_plots"]
    # Sliding window [s of plot time]: segments that ended longer ago than this behind the
    # newest plot are removed. Longer = smaller σ but slower to follow a bias that drifts.
    # Changeable at run time.
    window_length: 3600.0
    # Period of bias_estimate publication [s]; it is also published as soon as segments
    # close (at most every min_publish_interval). Changeable at run time.
    publish_period: 1.0
    min_publish_interval: 0.05
    # JSON file keeping the closed segments across restarts ('' = none). A corrupt state file
    # of ours is reported and renamed *.corrupt-<time>, never trusted; any other existing path
    # (a directory, another file) stops the node and is never touched.
    state_file: ""
    # A plot stamped more than max_time_jump [s] ahead of the newest is rejected as a bogus
    # stamp (it would expire the window and make its aircraft's next plots look out of
    # order), unless jump_confirm such plots in a row show the feed's clock really moved on.
    max_time_jump: 60.0
    jump_confirm: 200
    # Linearise new segments about the current estimate (removes the small-angle bias of
    # the model for biases of a degree or more; harmless for small ones).
    derotate: true
    # Biases solved for, for every radar (interfaces.md): azimuth_bias λ (required; the paper's
    # model is ["azimuth_bias"] alone), range_bias b [m], range_gain g [1], time_bias τ [s]
    # (measured range = (1 + g)·r + b, stamp = measurement time + τ). The default estimates all
    # four: with real range/time biases present, λ alone comes out off by many σ, and b without
    # g absorbs g·r (README, "Which biases are estimated"). Read at start-up.
    estimate: ["azimuth_bias", "range_bias", "range_gain", "time_bias"]
    # Radars alone see only differences of time biases (a common τ shifts every track along
    # its velocity). The mean τ of the radars gets a weak zero-mean prior of this σ [s]; it acts
    # on that direction alone, so λ, b, g and τ_k − τ_l do not depend on it. Read at start-up.
    time_bias_prior: 1.0
    # Straight-segment detection (core/segmenter.py). Defaults suit en-route traffic,
    # σφ ≈ 0.08°; measured on 100 aircraft over 30 min of the Novosibirsk network.
    segment:
      epsilon: 0.3              # paper's ε: segment closes when a radar's range changed by this fraction
      delta: 0.3                # paper's δ: ... or when e1/e2 of a radar turned by this angle [rad]
                                # (the GLS uses each plot's own geometry, so larger segments cost no bias)
      max_gap: 30.0             # ... or after this long without a plot of the aircraft [s] (3 scans of 10 s)
      max_duration: 300.0       # longest segment [s]
      min_duration: 30.0        # shorter segments are dropped: pieces between manoeuvre cuts in turns are short
      significance: 0.01        # false-alarm probability of the χ² test of a whole segment's straight-line fit
      manoeuvre_window: 12.0    # the last 12 s of plots are tested on every plot: catches a turn's onset
      window_significance: 0.001
      outlier_gate: 0.0001      # false-alarm probability of the gross-error gate on one plot
      outlier_lookahead: 3      # following plots that must fit for a failing plot to be an outlier
      min_plots_per_radar: 5    # plots a radar needs in a segment to count
      min_radars: 2             # radars a segment needs (one radar cannot see its own bias)
      reorder_window: 15.0      # plots wait this long [s] so batches of different radars interleave in order
      release_step: 5.0         # held plots are processed on a fixed 5 s grid (deterministic)
      max_aircraft: 10000       # most aircraft followed at once (memory bound); beyond it the one heard
                                # longest ago is evicted (closed.evicted on /diagnostics)

    # ---- synthetic_radars ----------------------------------------------------------------
    # True biases λ_k [rad] to simulate, in radar_ids order (0.3°, −0.2°, 0.25°, −0.35°).
    true_azimuth_bias: [0.005236, -0.003491, 0.004363, -0.006109]
    # True range biases b_k [m], range gains g_k [1] and time-stamp biases τ_k [s], radar_ids order
    # (measured range = (1 + g)·r + b; a plot is stamped τ after it was measured). Zero: the paper's model.
    true_range_bias: [0.0, 0.0, 0.0, 0.0]
    true_range_gain: [0.0, 0.0, 0.0, 0.0]
    true_time_bias: [0.0, 0.0, 0.0, 0.0]
    n_targets: 40             # aircraft in the air at any time
    turn_fraction: 0.0        # share of flight time in coordinated turns (0.3 = 30 %)
    seed: 1                   # master seed: the same seed gives the same plots
    time_scale: 1.0           # simulated seconds per wall second (the demo runs faster)
    duration: 0.0             # simulated seconds to publish, 0 = forever
    start_time: 0.0           # stamp of simulated t = 0 [s, epoch]; 0 = wall clock at start
    topic: "radar_plots"
    per_radar_topics: false   # true: radar k publishes on "<topic>/<radar id>" instead
    wait_for_subscribers: 0   # hold simulated time at 0 until this many subscribers match
    sectors_per_scan: 8       # RadarPlotArray messages per antenna revolution
    max_plot_rate: 50000.0    # pacing cap [plots per wall second]: reliable DDS loses unpaced bursts
    detection_probability: 1.0
    gross_error_probability: 0.0

    # ---- accuracy_server -----------------------------------------------------------------
    # Grid of the precomputed accuracy map in plane Π [m]; .nan = the sites' bounding box
    # widened by grid_margin.
    x_min: .nan
    x_max: .nan
    y_min: .nan
    y_max: .nan
    grid_margin: 100000.0        # [m]
    resolution: 2000.0           # node spacing [m]
    tolerance: 0.001             # relative J_k error allowed from interpolation; cells that miss it are evaluated exactly
    max_points_per_request: 100000
    cache_dir: "~/.cache/radar_bias_ros"   # grids cached by a hash of their inputs; "" = no cache
    frame_id: "map"              # frame of the published accuracy_map (OccupancyGrid) and accuracy_map/raw (Image)
    occupancy_percentile: 99.0   # accuracy_map level 100 = this percentile of sqrt(J)
    config_file: ""             # another network file to read radar_ids/radars from ("" = this one)
    follow_parameters: false     # true = recompute in the background when radars.* / grid parameters change

