# Parameters of the rewag_ros geolocalizer node:
#   geolocalizer --ros-args --params-file config/geolocalizer.yaml
# (ros2 run rewag_ros geolocalizer ... on a colcon install). Generated from the fields of
# GeolocalizerConfig and LocalizerConfig by `rewag params --write`; doc/node.md has the table.
geolocalizer:
  ros__parameters:
    # configure and activate on start-up (no lifecycle manager needed)
    autostart: true
    # model weights (.safetensors), or a warp field whose field map the DB holds (`rewag db
    #   field`); empty: the shipped warp field if the DB holds a field map, else the shipped
    #   default network
    weights_path: ''
    # tile database directory; empty: the bundled demo database
    db_path: ''
    # heading from 'imu' (Imu orientation, ENU yaw), 'compass' (Float64 bearing) or 'magnetometer'
    #   (MagneticField in base_link, with the declination) (one of imu, compass, magnetometer)
    heading_source: compass
    # compass bearing units: 'deg' or 'rad' (one of deg, rad)
    compass_units: deg
    # east-positive magnetic declination: true = magnetic bearing + this (rad)
    magnetic_declination_rad: 0.0
    # use camera_info intrinsics to map images to the crop
    use_camera_info: true
    # sensor_msgs/Image input (sensor-data QoS)
    image_topic: camera/image_raw
    # sensor_msgs/CameraInfo input
    camera_info_topic: camera/camera_info
    # nav_msgs/Odometry input (odom -> base_link)
    odom_topic: odom
    # sensor_msgs/Imu input (heading_source 'imu')
    imu_topic: imu/data
    # std_msgs/Float64 bearing input (heading_source 'compass')
    compass_topic: compass/bearing_deg
    # PoseWithCovarianceStamped: re-seed the filter
    initialpose_topic: initialpose
    # frame of ~/pose and ~/particles
    global_frame_id: map
    # odometry frame (for the map -> odom transform)
    odom_frame_id: odom
    # robot base frame
    base_frame_id: base_link
    # particles published on ~/particles (decimated)
    max_published_particles: 500
    # publish ~/fix (NavSatFix) when the tile DB is georeferenced
    publish_fix: true
    # broadcast map -> odom on /tf (tf2_msgs/TFMessage, REP-105)
    tf_broadcast: true
    # post-date map -> odom by this much: how long it stays valid (s, as AMCL)
    transform_tolerance: 1.0
    # ~/particles as 'nav2' (nav2_msgs/ParticleCloud, with weights, as AMCL) or 'pose_array'
    #   (geometry_msgs/PoseArray) (one of nav2, pose_array)
    particle_cloud_type: nav2
    # period of /diagnostics (s)
    diagnostics_period_s: 1.0
    # minimum time between two warnings of one kind (s)
    warn_throttle_s: 5.0
    # torch CPU threads for the network (1 is fastest on a small, busy CPU)
    torch_threads: 1
    # a frame waits up to this long (wall-clock s) for odometry stamped at or after it, so its
    #   update moves the particles all the way to it; 0 measures it at once
    odom_wait_s: 0.5
    # a stamp this much older than the previous one is a time jump (reset baseline)
    time_jump_tolerance_s: 0.5
    # 'raw' (sensor_msgs/Image on image_topic) or 'compressed' (JPEG/PNG
    #   sensor_msgs/CompressedImage on <image_topic>/compressed) (one of raw, compressed)
    image_transport: raw
    # camera mounting yaw on base_link, CCW positive (rad; /tf_static overrides it)
    camera_yaw_rad: 0.0
    # take the mounting yaw from the base_frame_id -> image frame transform on tf_static_topic when
    #   one arrives (needs the tf2_msgs package)
    camera_yaw_from_tf: true
    # tf2_msgs/TFMessage static transforms input
    tf_static_topic: /tf_static
    # sensor_msgs/MagneticField input, tesla (heading_source 'magnetometer')
    magnetometer_topic: imu/mag
    # level the magnetic field with the newest Imu orientation on imu_topic (heading_source
    #   'magnetometer')
    tilt_compensation: true
    # with autostart: exit with status 1 after a failed configure (else stay up in the error state,
    #   waiting for a lifecycle transition)
    exit_on_configure_failure: true
    localizer:
      # number of particles (30,000 in the paper)
      particles: 30000
      # initial particles: 'uniform' over the tile DB, 'gaussian' around init_mean with init_std_m,
      #   or 'pose' (all at init_mean) (one of uniform, gaussian, pose)
      init_mode: uniform
      # initial (x, y) in the map frame, metres (gaussian / pose init) (empty/NaN: unset)
      init_mean: []
      # isotropic std of the gaussian initialisation (m)
      init_std_m: 900.0
      # odometry translation noise as a fraction of distance
      dist_noise_frac: 0.02
      # heading noise per update as a fraction of a full turn
      heading_noise_frac: 0.01
      # sigma of the Gaussian measurement model on (1 - cosine similarity), per update; unset: the
      #   weights' calibration (`rewag calibrate`), else 0.3 (0.4 for a warp field) (empty/NaN:
      #   unset)
      measurement_sigma: .nan
      # calibrated sigma: exponent t of the calibration's looks per update in sigma / sqrt(looks^t)
      #   (0: single-frame sigma, 1: fully tempered for correlated frames)
      measurement_tempering: 0.25
      # outlier mixture weight z: p = (1 - z) N(1 - s; sigma) + z bounds what one bad frame costs
      #   (0: off)
      measurement_outlier: 0.0
      # tiles compared per particle: 1 (its own tile) or 4 (+ the 3 neighbours whose footprint
      #   holds it, similarities averaged)
      measurement_tiles: 1
      # with a field map: the heaviest tile-sized cells of the cloud re-scored per update by the
      #   field's teacher (the view-warp matcher) on the map's imagery, about 25 ms a cell, none
      #   once one cell holds 99 % of the weight (0: off; else 2-32)
      mode_check_modes: 4
      # sigma of the Gaussian measurement model on (1 - teacher cosine) of the mode check
      mode_check_sigma: 0.5
      # filter update after this much translation (m)
      update_min_d: 5.0
      # filter update after this much rotation (rad)
      update_min_a: 0.35
      # resample when ESS < threshold * N
      resample_threshold: 0.1
      # resampling scheme (one of systematic, stratified, multinomial)
      resampler: systematic
      # AMCL-style slow likelihood average rate (0 disables injection)
      alpha_slow: 0.0
      # AMCL-style fast likelihood average rate
      alpha_fast: 0.0
      # std of the jitter added to every particle after resampling (m, 0: off)
      roughening_m: 0.0
      # use the tile DB's drivable-area map (`rewag db drivable`) as a prior: particles start, re-
      #   start and are injected on roads only, and lose drivable_penalty nats per update off them;
      #   'auto': when the DB has the map, 'always': require it, 'never' (one of auto, always,
      #   never)
      road_prior: auto
      # with the road prior: log-weight (nats) a particle off the roads loses per update (0: start
      #   on roads only)
      drivable_penalty: 1.0
      # with the road prior: start particles only on roads running within this angle of the compass
      #   heading (deg; 0: any road)
      init_heading_tolerance_deg: 22.5
      # initial, re-initialised and injected particles: 'random' (i.i.d.) or 'sobol' (scrambled
      #   Sobol, quasi-random: even coverage, same distribution) (one of random, sobol)
      init_sampler: sobol
      # reported position: 'mean' of all particles, or 'cluster': the mean of the heaviest tile-
      #   sized cell and its neighbours, as AMCL reports (the covariance is the whole cloud's about
      #   it either way) (one of mean, cluster)
      estimate: cluster
      # converged when the RMS spread is below this (m); unset: the tile size (empty/NaN: unset)
      converged_spread_m: .nan
      # evidence against a lock (calibrated nats, CUSUM) at which it is declared lost and the
      #   particles are re-spread (0: no lock monitoring)
      lock_alarm_nats: 6.0
      # evidence for a collapsed cloud (calibrated nats) before it is reported as a lock
      #   ('tracking', converged)
      lock_confirm_nats: 2.0
      # evidence that confirms a lock: 'place': the reported place's (the particles within 1.5
      #   tiles of it) since it became the estimate, also before the cloud collapsed onto it;
      #   'collapse': the whole cloud's since it collapsed (one of place, collapse)
      lock_support: place
      # fraction of the particles re-spread over the map when a lock is lost
      lock_respread_fraction: 0.9
      # random seed of the filter (same seed -> same particles)
      seed: 0
      # network variant the weights must be ('auto': whatever they are) (one of auto, rewag,
      #   heading_only, wag)
      variant: auto
