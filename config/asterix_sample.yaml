# Radar network of the sample recording cat_034_048.pcap shipped inside the asterix-decoder
# package (pip install asterix-decoder; asterix.get_sample_file("cat_034_048.pcap")):
# 0.45 s of real CAT048/CAT034 traffic of seven radars of one centre (SAC 25), captured on
# 2016-05-05 at 07:35:56 UTC, each feed twice (redundant LANs 232.1.1.x and 232.2.1.x).
#
# Use:  radar-bias import-asterix "$(python -c 'import asterix; print(asterix.get_sample_file("cat_034_048.pcap"))')" \
#           --config config/asterix_sample.yaml --out sample_bag
#       asterix_bridge --ros-args --params-file config/asterix_sample.yaml -p source:=file -p file_path:=...
#
# WHERE THE SITES COME FROM — read before trusting any position computed with this file:
#   R12 (SAC 25 / SIC 12) is REAL: the recording's own CAT034 message of that radar carries
#       item I034/120 "3D position of data source": 43.57102202° N, 16.40606241° E, 780 m.
#   The six others send no I034/120, and no public source at hand maps these SIC codes to
#   sites. Their positions below are PLACEHOLDERS: plausible hill-top places in the region,
#   chosen by hand so that every plot of the recording has a closed slant geometry. The
#   mapping of a SIC to a place is a guess. Plots of those radars are placed consistently
#   with these sites (the import and the tests work), but not where the aircraft really were.
#   Replace them with the operator's surveyed antenna positions before real use.
# Rotation periods: from the recording (CAT034 I041 gives 4.945 s for SIC 12; the sector
#   crossing messages and the plots' time/azimuth slope give 5 s for SIC 11–14, 10 s for
#   201/204/205). σ_r, σ_φ: typical Mode S values (not measured).
/**:
  ros__parameters:
    radar_ids: ["R11", "R12", "R13", "R14", "R201", "R204", "R205"]
    # Tangent point of plane Π (x east, y north) [deg]; centre of the network, on the ellipsoid.
    origin: {latitude: 44.5, longitude: 16.0}
    radars:
      R11:  {latitude: 45.8980, longitude: 15.9690, altitude: 1030.0, sac: 25, sic: 11,    # placeholder
             sigma_range: 40.0, sigma_azimuth: 0.0010, rotation_period: 5.0, plots_per_segment: 20}
      R12:  {latitude: 43.57102202219, longitude: 16.40606241326, altitude: 780.0, sac: 25, sic: 12,  # from I034/120
             sigma_range: 40.0, sigma_azimuth: 0.0010, rotation_period: 4.945, plots_per_segment: 20}
      R13:  {latitude: 45.2770, longitude: 14.2010, altitude: 1400.0, sac: 25, sic: 13,    # placeholder
             sigma_range: 40.0, sigma_azimuth: 0.0010, rotation_period: 5.0, plots_per_segment: 20}
      R14:  {latitude: 45.7420, longitude: 16.0690, altitude: 110.0, sac: 25, sic: 14,     # placeholder
             sigma_range: 40.0, sigma_azimuth: 0.0010, rotation_period: 5.0, plots_per_segment: 20}
      R201: {latitude: 42.6500, longitude: 18.1000, altitude: 410.0, sac: 25, sic: 201,    # placeholder
             sigma_range: 70.0, sigma_azimuth: 0.0014, rotation_period: 10.0, plots_per_segment: 10}
      R204: {latitude: 45.3000, longitude: 18.4000, altitude: 1600.0, sac: 25, sic: 204,   # placeholder
             sigma_range: 70.0, sigma_azimuth: 0.0014, rotation_period: 10.0, plots_per_segment: 10}
      R205: {latitude: 44.1000, longitude: 15.3500, altitude: 800.0, sac: 25, sic: 205,    # placeholder
             sigma_range: 70.0, sigma_azimuth: 0.0014, rotation_period: 10.0, plots_per_segment: 10}

# The estimator (bias_estimator, radar-bias estimate) solves, by default, for every bias kind of
# every radar: azimuth bias λ, range bias b [m], range gain g [1] and time-stamp bias τ [s]
# (README, "Which biases are estimated"). To estimate the paper's λ alone, or a subset, add e.g.
#     estimate: ["azimuth_bias", "range_bias", "time_bias"]
#     time_bias_prior: 1.0     # σ [s] of the weak prior on the radars' mean τ (unobservable from radars)
# under ros__parameters above, or give -p estimate:="[azimuth_bias]" / --estimate azimuth_bias.

# Parameters of the ASTERIX bridge node (asterix_bridge), with their defaults. They are left
# out of this file on purpose: a node-specific section here would outrank `-p name:=value` on
# the command line (rcl gives node-specific file entries precedence over `-p`). Set them with
# -p, or copy this block into a file of your own (uncommented) and pass it as a second --params-file.
# asterix_bridge:
#   ros__parameters:
#     source: "udp"            # "udp": a live feed; "file": replay file_path (pcap or raw ASTERIX)
#     address: "0.0.0.0"       # udp: local address to bind
#     port: 21112              # udp: local port (the sample's feed of R12 on LAN A is 232.1.1.12:21112)
#     multicast_group: ""      # udp: e.g. "232.1.1.12"; empty = unicast
#     interface: ""            # udp: local interface address for the multicast join; empty = any
#     file_path: ""            # file: the recording
#     replay_rate: 1.0         # file: × real time (pcap capture times; raw files: plot times); 0 = at once
#     wait_for_subscribers: 0  # file: start once this many subscriptions listen on the plot topic
#     date: ""                 # YYYY-MM-DD of the I048/140 times of day; empty = capture / reception date
#     default_altitude: -1.0   # h_t [m] for plots without a valid flight level; < 0 = skip them (counted)
#     dedupe: true             # drop records repeated by redundant feeds (LAN A/B)
#     source_map: [""]         # extra "sac/sic=radar_id" entries beside radars.<id>.sac/sic
#     topic: "radar_plots"     # RadarPlotArray topic
#     reference_ids: [""]      # CAT021 (ADS-B) sources, e.g. ["ADSB"]; empty = CAT021 counted other_category
#     reference_topics: [""]   # ReferencePlotArray topic: CAT021 reports are published on the first
#     reference_source_map: [""]  # "sac/sic=ADSB" entries; empty with one reference id = every CAT021 source
#     cat021_edition: "2"      # "2" (editions 2.x) or "0.26" (the older time and quality items)
#     diagnostics_period: 1.0  # [s]
