# The paper's AMB-flexible rotor facility (Su, Gu, Keogh, Yu, Ren: "Shock-induced persistent contact
# and synchronous re-levitation control in an AMB-rotor system"), as a simulated rig.
# "paper §x" marks a number the paper gives; "chosen" marks a number we chose (set G: found from set E of
# ../shared/DESIGN.md by a search against the paper's behaviour) — sim_rig/CALIBRATION.md has how.
# Positions are metres from the non-drive end; x horizontal, y vertical (up).
schema_version: 1
rig_id: paper-rig
kind: simulated
description: AMB-flexible rotor facility of the reference paper, simulated (set G, gravity on)
gravity_m_per_s2: 9.81                      # chosen: gravity on (the paper's analysis has none)
tdb_centres_on_static_equilibrium: true     # chosen: TDBs aligned on the levitated sag, as on a real rig

shaft:
  length_m: 2.0                             # paper §2.2
  outer_diameter_m: 0.070                   # chosen (solid steel; gives 100 kg total with the disks, paper §2.2)
  inner_diameter_m: 0.0                     # chosen
  youngs_modulus_pa: 2.1e11                 # chosen (steel)
  poisson_ratio: 0.3                        # chosen (steel)
  density_kg_m3: 7850                       # chosen (steel)
  n_elements: 15                            # paper §3.1: 15 beam elements (the mesher adds nodes at components)
  damping_alpha_per_s: 0.0                  # chosen
  damping_beta_s: 2.0e-6                    # chosen: structural damping C = 2e-6 K

disks:                                      # paper §2.2: four 10 kg disks of 10 cm radius
  - {name: Disk1, position_m: 0.639, mass_kg: 10.0, radius_m: 0.10, width_m: 0.04}   # positions (0.235 m pitch), width chosen
  - name: Disk2
    position_m: 0.874
    mass_kg: 10.0
    radius_m: 0.10
    width_m: 0.04
    unbalance: {amount_kg_m: 0.01, phase_rad: 0.0}   # paper §2.2: 10^4 g·mm at Disk 2; phase chosen
  - {name: Disk3, position_m: 1.109, mass_kg: 10.0, radius_m: 0.10, width_m: 0.04}
  - {name: Disk4, position_m: 1.344, mass_kg: 10.0, radius_m: 0.10, width_m: 0.04}

amb:
  bias_current_a: 4.3                       # paper §2.2
  negative_stiffness_n_per_m: 2.0e6         # paper §2.2
  current_gain_n_per_a: 487.0               # paper §2.2
  peak_force_n: 1500.0                      # paper §2.2 (approximately)
  air_gap_m: 1.2e-3                         # paper §2.2: rotor/lamination radial clearance
  control_current_limit_a: 4.3              # chosen: a coil current never reverses (|Ic| <= I0)
  axis_angles_deg: [45.0, -45.0]            # chosen: axes at ±45° from vertical like the sensors (weight shared)
  bearings:
    # chosen; per-bearing gain scales on Kp and Kd (commissioned per bearing, as on a real rig)
    - {name: AMB1, position_m: 0.28, kp_scale: 1.028, kd_scale: 0.935}
    - {name: AMB2, position_m: 1.72, kp_scale: 0.935, kd_scale: 0.903}

controller:
  sample_rate_hz: 10000.0                   # paper §4.1: 10 kHz
  kp_a_per_m: 7261.0                        # chosen (set G)
  ki_a_per_m_s: 6.19e4                      # chosen (set G)
  kd_a_s_per_m: 8.58                        # chosen (set G)
  derivative_filter_hz: 1820.0              # chosen: derivative filter time constant 1/(2π·1820) s
  preload_integrators: true                 # chosen: start levitated with the weight force in the integrators
  force_linearisation: true                 # chosen: coil currents from inverting Eq. 2, so the loop is the bias-point
                                            # law at any operating point (the weight no longer detunes it)

tdbs:
  - name: TDB1
    kind: bushing                           # paper §2.2: bronze bushing on stiff springs and dampers
    position_m: 1.015                       # chosen (paper: "close to the rotor disks"): between Disk2 and Disk3
    clearance_m: 0.45e-3                    # paper §2.2
    contact_stiffness_n_per_m: 9.7e7        # chosen (bushing support in series)
    contact_damping_n_s_per_m: 8.8e3        # chosen (bushing support damper)
    friction_coefficient: 0.15              # paper §3.1
    friction_velocity_tolerance_m_per_s: 0.01   # chosen
    force_exponent: 1.0                     # chosen: linear penalty law
  - name: TDB2
    kind: rolling                           # paper §2.2
    position_m: 0.18                        # chosen: 0.10 m outboard of the AMB
    clearance_m: 0.7e-3                     # paper §2.2
    contact_stiffness_n_per_m: 5.69e7       # chosen
    contact_damping_n_s_per_m: 2.0e3        # chosen
    friction_coefficient: 0.15              # chosen (same as TDB1)
    friction_velocity_tolerance_m_per_s: 0.01   # chosen
    force_exponent: 1.0                     # chosen
  - name: TDB3
    kind: rolling                           # paper §2.2
    position_m: 1.82                        # chosen: 0.10 m outboard of the AMB
    clearance_m: 0.7e-3                     # paper §2.2
    contact_stiffness_n_per_m: 5.69e7       # chosen
    contact_damping_n_s_per_m: 2.0e3        # chosen
    friction_coefficient: 0.15              # chosen
    friction_velocity_tolerance_m_per_s: 0.01   # chosen
    force_exponent: 1.0                     # chosen

sensors:
  sensitivity_v_per_m: 7874.0               # chosen: 7.87 V/mm (200 mV/mil eddy-current probe)
  offset_v: 10.0                            # chosen: output at the nominal gap
  range_v: [0.5, 19.5]                      # chosen: linear range of the driver (about ±1.2 mm)
  noise_v_rms: 0.005                        # chosen: 5 mV rms (0.6 µm), seeded
  planes:                                   # paper §2.2: pairs at ±45° either side of vertical
    - name: S1S2
      position_m: 1.085                     # paper §2.2: 7 cm from TDB1 (clear of Disk3's face by 4 mm)
      probes: [{name: S1, angle_deg: 45.0}, {name: S2, angle_deg: -45.0}]
    - name: S3S4
      position_m: 0.28                      # paper §2.2: at AMB1 (collocated)
      probes: [{name: S3, angle_deg: 45.0}, {name: S4, angle_deg: -45.0}]
    - name: S5S6
      position_m: 1.72                      # paper §2.2: at AMB2 (collocated)
      probes: [{name: S5, angle_deg: 45.0}, {name: S6, angle_deg: -45.0}]
    - name: S7S8
      position_m: 1.89                      # chosen (the paper does not place S7/S8): 7 cm outboard of TDB3
      probes: [{name: S7, angle_deg: 45.0}, {name: S8, angle_deg: -45.0}]

shock:
  amplitude_a: 3.0                          # paper §2.3: half-sine current impulse, 3 A
  duration_s: 0.012                         # paper §2.3: 12 ms period

speed:
  max_hz: 100.0                             # paper §2.2: motor up to 6,000 rpm
  max_ramp_hz_per_s: 5.0                    # chosen: frequency-converter ramp limit

relevitation:
  detect_radius_m: 290.0e-6                 # paper §4.1: r1
  release_radius_m: 250.0e-6                # paper §4.1: r2
  window_samples: 1500                      # paper §4.1: n at 10 kHz
  smc_epsilon_per_s: 10.0                   # paper §4.2: ε
  pssc_max_current_a: 2.0                   # chosen: bound on the synchronous compensation current per axis
  pssc_hold_s: 0.1                          # paper §4.1: I_d acts for Δt = 0.1 s after release
  pssc_phase_rate_rad_per_s: 3.14159        # chosen: β ramp rate of the phase search
  command_ttl_s: 0.5                        # chosen: supervisor commands lapse after 0.5 s unless renewed
  max_command_ttl_s: 5.0                    # chosen: the controller refuses longer TTLs

# The condition monitor (rigconfig.schema.Monitor; optional, every key defaults to the value below). Lengths are
# fractions of the TDB clearance c (per sensor plane: Cmin, the clearance of the nearest TDB), so they carry over
# to another rig; the µm are this rig's, from its model (rigmodel.analytic: free-whirl 1X point E at the TDB, rub
# roots on the clearance circle, monitor.contact). At the running speed of the shock experiment, 28 Hz, TDB1 has
# c = 450 µm, a free orbit |E| = 420 µm and a rub at 450–454 µm (S1S2: 424 µm free, 453 µm in rub): only 30 µm of
# radius apart, while the 1X point jumps by D = 51 µm to the nearest rub root. "measured" numbers come from the
# tests named in monitor/README.md.
monitor:
  min_speed_hz: 1.0                         # chosen: below 1 Hz a revolution lasts > 1 s (no 1X analysis)
  # keyphasor: the simulated rig's pulse is 5 V for 10° of rotation, else 0 V (sim_rig.simulator)
  keyphasor_high_v: 3.5                     # chosen: TTL-like levels of a 0/5 V pulse; edge timed at their mean
  keyphasor_low_v: 1.5                      # chosen (as above)
  keyphasor_tolerance: 0.25                 # chosen: ±25 % of a period; a 5 Hz/s ramp changes it 5 % a turn at 10 Hz
  keyphasor_lost_turns: 3.5                 # chosen: 3.5 periods without a pulse = lost (speed channel takes over)
  keyphasor_fault_anomalies: 3              # chosen: one glitch is counted, three in ...
  keyphasor_fault_window_turns: 20          # ... 20 turns are a KEYPHASOR_FAULT
  keyphasor_ok_turns: 20                    # chosen: 20 clean turns clear it
  speed_average_turns: 8                    # from the model: 1 sample (0.1 ms) of period jitter moves E by ~6 µm at
                                            # 28 Hz, over 8 turns by < 1 µm
  keyphasor_offset_rad: 0.0                 # the simulated rig's mark is at the unbalance angle; a real rig's offset
                                            # is learnt by the commissioning baseline (measured: 30° to 0.2°)
  # contact thresholds, per TDB and speed from the model (monitor.contact)
  uv_detect_fraction: 0.5                   # from the model: half way from E to the nearest rub root: TDB1 at 28 Hz
                                            # D = 51 µm -> 26 µm (30 Hz: 99 µm; 35 Hz: 106 µm)
  uv_release_fraction: 0.5                  # chosen: release at half the detect distance (TDB1 28 Hz: 13 µm)
  near_clearance_fraction: 0.05             # from the model: evidence needs a turn's largest TDB radius >= 0.95 c =
                                            # 428 µm, above the 28 Hz free orbit (420 µm)
  min_uv_separation_fraction: 0.02          # measured: 2 % c = 9 µm, 24x the TDB estimate's 0.38 µm RMS error
  min_radius_separation_fraction: 0.15      # from the model: radius alone needs c − |E| >= 68 µm; at 28 Hz it is
                                            # 30 µm (off), at 30 Hz 115 µm, at 35 Hz 212 µm (on)
  radius_detect_fraction: 0.75              # paper §4.1 "slightly less than the clearance": r1 = |E| + 0.75 (c − |E|):
                                            # 30 Hz 421 µm, 35 Hz 397 µm (release r2 = (r1 + |E|)/2: 378, 318 µm)
  # contact state machine (once per turn)
  contact_confirm_turns: 2                  # measured: the 35 Hz bounce can be two turns short (57 ms)
  sensor_fault_hold_s: 0.06                 # daq flags a stuck probe after 500 samples (50 ms, daq.calibration)
  persistent_cycles: 4                      # paper §4.2: SMC started after ~0.15 s of contact; 4 turns at 28 Hz = 0.14 s
  circle_tolerance_fraction: 0.05           # from the model: ±23 µm around c holds the rub (450–454 µm), not the free
                                            # orbit at 28 Hz (30 µm inside)
  sync_tolerance_deg: 10.0                  # measured: the rub settling onto its root drifts 2–6° a turn (30 Hz)
  forward_ratio_min: 0.8                    # chosen: synchronous forward rub is a forward whirl
  ripple_tolerance_fraction: 0.05           # chosen: a turn's radius ripple up to 23 µm at TDB1 is smooth
  release_s: 0.3                            # chosen: 8 turns at 28 Hz below the release thresholds end contact
  bounce_revolutions: 2                     # measured: the 35 Hz bounce (contact ends 0.06–0.13 s after the shock)
  backward_revolutions: 4                   # measured: the shock's own transient is up to 78 % backward for 2 turns
  backward_share_min: 0.6                   # chosen: backward components dominate the full spectrum
  # commissioning baseline
  baseline_min_revolutions: 20              # chosen: 0.7 s of free whirl at 28 Hz
  baseline_weight: 0.05                     # chosen: exponential average over ~20 turns
  baseline_steady_fraction: 0.01            # measured: the free whirl's 1X scatters ~1 µm a turn; 1 % c = 4.5 µm
  # machinery protection (fractions of Cmin; TDB1 450 µm for S1S2)
  zone_fractions: [0.3, 0.4, 0.5]           # after ISO 14839-2 zones A–D, recalled and not checked against the
                                            # standard (monitor/README.md); the 28 Hz free whirl at S1S2 (0.94) is zone D
  alert_fraction: 0.95                      # from the model: 428 µm, above the 28 Hz free whirl at S1S2 (424 µm),
                                            # below its rub (453 µm)
  danger_fraction: 1.0                      # the clearance: 450 µm at S1S2, passed in rub (453 µm)
  alarm_hysteresis: 0.05                    # chosen: a level clears 5 % below itself
  alert_delay_s: 1.0                        # chosen: API 670-style time delays
  danger_delay_s: 0.5                       # chosen
  zone_delay_s: 1.0                         # chosen
  clear_delay_s: 1.0                        # chosen
  coil_overload_fraction: 0.98              # of amb.control_current_limit_a (4.3 A)
  coil_overload_share: 0.05                 # measured: AMB2 touches its limit on 0.5 % of the samples of the 28 Hz
                                            # free whirl; 10x that, or the 12 ms shock, is an overload
  coil_overload_delay_s: 0.1                # chosen
  overspeed_fraction: 1.02                  # of speed.max_hz: 102 Hz
  overspeed_delay_s: 0.1                    # chosen
  startup_inhibit_s: 1.0                    # the simulated rig ramps its unbalance in over 1 s; the window fills in 0.15 s
  # advisory, records, node
  bistable_dwell_s: 5.0                     # chosen: BISTABLE_RISK after 5 s in a bi-stable band of the rub map
  runup_bin_hz: 0.25                        # the rub map's grid (rigmodel.analytic_cache, 0.25 Hz)
  stale_after_s: 0.5                        # 50 frame periods at the bus's 100 blocks/s
  incident_pre_s: 2.0                       # chosen: the free whirl before the shock, 60 turns at 30 Hz
  incident_post_s: 3.0                      # chosen: re-levitation and the 1 s free it must hold (relevitate)
