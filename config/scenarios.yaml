# The paper's four experiments (Figs 6-9) and the robots (Sec. VI).
# Each scenario keeps the paper's excitation (lambda, alpha) runnable as `paper` and the
# values this package uses by default as `tuned` (see README, "Differences from the paper").
robots:
  rob1: {mass: 85.0, wheel_radius: 0.195, wheel_separation: 0.45, gear_ratio: 85.33,
         encoder_lines: 2048, v_max: 0.5, omega_max: 0.5, a_max: 5.0}
  rob2: {mass: 121.0, wheel_radius: 0.195, wheel_separation: 0.45, gear_ratio: 85.33,
         encoder_lines: 2048, v_max: 0.5, omega_max: 0.5, a_max: 5.0}
# Plant of the simulated robot (rmpc_demo, rmpc_controller/sim/plant.py): the motors (the
# paper's 72.1 mN m/A; the current limit is ours) and the road surfaces of Fig. 5. Defaults of
# a road are ideal (no slip, no load); see RoadSpec for the meaning and range of each key.
motor: {torque_constant: 0.0721, peak_current: 4.0, gear_efficiency: 0.85}
roads:
  ceramic_tile:    # smooth: low friction, creep slip; hard accelerations slide
    {friction: 0.2, creep: 0.05, rolling_resistance: 0.01}
  flat_hard: {}    # nominal
  rough_concrete:  # bumps load the motors (wheel-speed dips), the rolling radius varies
    {friction: 0.7, creep: 0.02, rolling_resistance: 0.02, bump_load: 4.0, bump_spacing: 0.1,
     bump_length: 0.03, radius_noise: 0.01}
  slope_10deg:     # concrete, 10 deg; ascent towards the goal of fig9 (from (-1, 1) to 0)
    {friction: 0.7, creep: 0.02, rolling_resistance: 0.015, slope_deg: 10.0,
     uphill_deg: -45.0}
# Overrides of the controller defaults (rmpc_controller/core/config.py), shared by all.
controller: {}
scenarios:
  fig6:
    robot: rob1
    road: ceramic_tile
    start: [3.0, 2.0, 0.0]
    payload: 0.0        # [kg] on top of the robot's mass
    paper: {lambda: 1.2, alpha: 0.62}
    tuned: {lambda: 0.75, alpha: 0.3}
  fig7:
    robot: rob2
    road: flat_hard
    start: [-2.0, -2.0, -1.0471975511965976]
    paper: {lambda: 1.05, alpha: 0.2}
    tuned: {lambda: 0.75, alpha: 0.3}
  fig8:
    robot: rob2
    road: rough_concrete
    start: [1.0, -1.0, -1.5707963267948966]
    paper: {lambda: 1.1, alpha: 0.04}
    tuned: {lambda: 0.75, alpha: 0.3}
  fig9:
    robot: rob1
    road: slope_10deg
    start: [-1.0, 1.0, 1.5707963267948966]
    paper: {lambda: 1.1, alpha: 0.04}
    tuned: {lambda: 0.75, alpha: 0.3}
# Monte-Carlo starts: |x|, |y| <= xy_max, any heading, goal at the origin.
random_starts:
  robot: rob1
  xy_max: 3.0
  tuned: {lambda: 0.45, alpha: 0.15}
