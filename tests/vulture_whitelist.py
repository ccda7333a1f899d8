"""Names vulture (tests/test_dead_code.py) cannot see used: each is reached by a rule it does not read.

Only true false positives belong here, each with the reason. Dead code is deleted, not listed.
"""
# ruff: noqa: B018  (a whitelist is bare names: vulture counts them as uses)

_ = object()  # vulture reads names only: `_.name` marks attribute `name` used

# Dispatch by name: getattr(self, f"_on_{message type}") for each MAVLink message the monitor reads.
_._on_heartbeat
_._on_attitude
_._on_odin_thruster_fault
_._on_local_position_ned
_._on_named_value_float
_._on_battery_status
_._on_mission_current
_._on_odin_plan_status
_._on_esc_info
_._on_odometry
_._on_statustext

# Dispatch by name: getattr(self, f"_send_{stream}") for each telemetry stream of DEFAULT_RATES.
_._send_sys_status
_._send_attitude
_._send_scaled_pressure
_._send_local_position_ned
_._send_vfr_hud
_._send_battery_status
_._send_actuator_output_status
_._send_esc_status
_._send_esc_info
_._send_odin_thruster_fault
_._send_odometry
_._send_mission_current
_._send_odin_plan_status

# casadi.Callback: CasADi calls these overrides of its C++ interface.
_.get_n_in
_.get_n_out
_.get_name_in
_.get_name_out
_.get_sparsity_in
_.eval

# python-can's BusABC interface: read by python-can (channel_info) and called by BusABC.recv.
_.channel_info
_._recv_internal

# Attributes that third-party objects read: pymavlink's parser and signing state, filterpy's filter.
_.robust_parsing
_.secret_key
_.sign_outgoing

# Named values of an enumeration, kept for readers: FS_GCS_ENABLE 2 is the failsafe's default
# branch (surface), ClockState mirrors the dialect's ODIN_SIM_CLOCK_STATE (FREE = 0 is "running").
_.FS_GCS_SURFACE
_.FREE

# Dataclass fields written into JSON with dataclasses.asdict (campaign results).
_.run_folder

# pymavlink parser framing state, reset by odin_fc.link.udp.DatagramParser (read by pymavlink).
_.buf_index
_.have_prefix_error
