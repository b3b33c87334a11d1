# The paper's four experiments (Figs 6-9) and the robots' masses (Sec. VI).
# The controller's parameters are those of config/<robot>.yaml (rmpc_node section), the same
# for every goal; each scenario keeps the paper's clock excitation (lambda, alpha) runnable as
# `paper` (rmpc_sim --excitation paper, --formulation paper).
# The robots by name: config/<name>.yaml holds each one's wheels, limits and controller; here
# only what the simulation adds, the mass of the simulated plant [kg].
robots:
  rob1: {mass: 85.0}
  rob2: {mass: 121.0}
# Plant of the simulated robot (rmpc_demo, rmpc_controller/sim/plant.py): the motors (the
# paper's 72.1 mN m/A; the current limit is ours) and the road surfaces of Fig. 5. Defaults of
# a road are ideal (no slip, no load); see RoadSpec for the meaning and range of each key.
motor: {torque_constant: 0.0721, peak_current: 4.0, gear_efficiency: 0.85}
roads:
  ceramic_tile:    # smooth: low friction, creep slip; hard accelerations slide
    {friction: 0.2, creep: 0.05, rolling_resistance: 0.01}
  flat_hard: {}    # nominal
  # Rough concrete: bumps of 3 mm that the wheel (r = 0.195 m) must climb, in half of the
  # 10 cm track segments, and a rolling radius varying by +-1 %. The numbers are estimates:
  # - bump_height 3 mm per 0.1 m: DIN 18202, Table 3 (flatness tolerances, gap under a
  #   straightedge between measuring points 0.1 m apart) allows 5 mm on row 2 (unfinished
  #   concrete surfaces with stricter requirements, and finished surfaces for minor purposes
  #   such as storerooms and basements) and 2 mm on row 3 (finished floors, e.g. screed as a
  #   wearing course); a rough, unground concrete floor lies in between (estimate).
  # - bump_length 3 cm, bump_spacing 0.1 m: ridges, trowel marks and aggregate edges of
  #   megatexture size (ISO 13473-1 / PIARC: wavelengths 50-500 mm, amplitudes up to tens of
  #   mm); the finer macrotexture (< 50 mm, texture depth ~0.5-1.5 mm for brushed concrete)
  #   is enveloped by the tyre and only appears in the rolling resistance (0.02, estimate).
  # - tyre_contact 2 cm: contact patch of a 0.39 m rubber tyre carrying ~600 N (estimate).
  # With these, the wheel centre's path over a bump has a peak slope of 0.117 (a rigid
  # wheel on a 3 mm step: 0.177), so a bump takes g 0.117 = 1.15 m/s^2 of a standing wheel's
  # motor (+ 0.2 m/s^2 rolling resistance, + y' y'' v^2 <= 0.14 m/s^2 at 0.5 m/s): Rob2's
  # 1.77 m/s^2 (Rob1's 2.5) climbs it from standstill, more slowly (RoadSpec, sim/road.py).
  # The radius variation (+-1 %, not seen by the encoders) is an estimate too.
  rough_concrete:
    {friction: 0.7, creep: 0.02, rolling_resistance: 0.02, bump_height: 0.003,
     bump_spacing: 0.1, bump_length: 0.03, tyre_contact: 0.02, radius_noise: 0.01}
  slope_10deg:     # concrete, 10 deg; ascent towards the goal of fig9 (from (-1, 1) to 0)
    {friction: 0.7, creep: 0.02, rolling_resistance: 0.015, slope_deg: 10.0,
     uphill_deg: -45.0}
scenarios:
  fig6:
    robot: rob1
    road: ceramic_tile
    start: [3.0, 2.0, 0.0]
    payload: 0.0        # [kg] on top of the robot's mass
    paper: {lambda: 1.2, alpha: 0.62}
  fig7:
    robot: rob2
    road: flat_hard
    start: [-2.0, -2.0, -1.0471975511965976]
    paper: {lambda: 1.05, alpha: 0.2}
  fig8:
    robot: rob2
    road: rough_concrete
    start: [1.0, -1.0, -1.5707963267948966]
    paper: {lambda: 1.1, alpha: 0.04}
  fig9:
    robot: rob1
    road: slope_10deg
    start: [-1.0, 1.0, 1.5707963267948966]
    paper: {lambda: 1.1, alpha: 0.04}
# Monte-Carlo starts (rmpc_sim --random-starts): |x|, |y| <= xy_max (--xy-max), any heading,
# goal at the origin; the robot's parameters as shipped.
random_starts:
  robot: rob1
  xy_max: 3.0
