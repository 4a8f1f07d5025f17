# One radar and an ADS-B ground station: the configuration of `radar-bias demo --config
# config/one_radar_adsb.yaml` (issue 11). A radar seen alone cannot see its own bias (turning a
# straight track about the only site gives another straight track), so the paper's method gives
# nothing here; with ADS-B positions as an unbiased reference every aircraft that broadcasts
# them gives segments that fix the radar's azimuth bias.
/**:
  ros__parameters:
    radar_ids: ["TOLMACHEVO_1"]
    radars:
      TOLMACHEVO_1:
        x: 0.0                  # site east in plane Π [m]
        y: 0.0                  # site north in plane Π [m]
        sigma_range: 70.0       # σ_r [m]
        sigma_azimuth: 0.0014   # σ_φ [rad]
        rotation_period: 5.0    # antenna period [s]
        plots_per_segment: 20   # N_k of the accuracy map
    # Reference sources (ReferencePlot.source_id) and the topics they arrive on: the estimator
    # subscribes to these; synthetic_radars publishes its ADS-B on adsb_topic, asterix_bridge
    # publishes CAT021 on the first reference topic.
    reference_ids: ["ADSB"]
    reference_topics: ["adsb/plots"]
    plot_topics: ["radar_plots"]
    window_length: 3600.0
    # synthetic_radars: the scenario of the demo
    true_azimuth_bias: [0.005236]   # λ [rad] (0.3°)
    n_targets: 15
    turn_fraction: 0.0
    seed: 1
    adsb_share: 1.0             # share of aircraft broadcasting ADS-B [0, 1]
    adsb_rate: 1.0              # reports per second per aircraft [Hz]
    adsb_sigma: 30.0            # σ per coordinate [m]
    adsb_topic: "adsb/plots"
