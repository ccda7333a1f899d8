<?xml version="1.0"?>
<!--
  ODIN MAVLink dialect: what the ODIN link needs beyond common.xml.

  common.xml, standard.xml and minimal.xml beside this file are verbatim copies of the files shipped
  with pymavlink 2.4.50 (PyPI, pymavlink/dialects/v20/). That common.xml predates ESC_INFO and
  ESC_STATUS, so they are declared here with the ids, field names, types and order of the
  published MAVLink message set (mavlink.io/en/messages/common.html), which gives the same wire
  format and CRC_EXTRA (tests/test_mavlink_dialect.py checks 251 and 10). It also predates
  MISSION_COUNT/MISSION_ACK.opaque_id and MISSION_CURRENT.mission_id: the plan identity travels in
  ODIN_PLAN_ITEM.plan_id and ODIN_PLAN_STATUS instead.

  Regenerate the Python module with:  python -m odin_fc.protocol.mavlink.regenerate
  See docs/mavlink.md.
-->
<mavlink>
  <include>common.xml</include>
  <version>3</version>
  <dialect>0</dialect>
  <enums>
    <enum name="ESC_CONNECTION_TYPE">
      <description>How the ESCs are connected (standard MAVLink values).</description>
      <entry value="0" name="ESC_CONNECTION_TYPE_PPM">
        <description>PPM pulses.</description>
      </entry>
      <entry value="1" name="ESC_CONNECTION_TYPE_SERIAL">
        <description>Serial bus.</description>
      </entry>
      <entry value="2" name="ESC_CONNECTION_TYPE_ONESHOT">
        <description>OneShot pulses.</description>
      </entry>
      <entry value="3" name="ESC_CONNECTION_TYPE_I2C">
        <description>I2C bus.</description>
      </entry>
      <entry value="4" name="ESC_CONNECTION_TYPE_CAN">
        <description>CAN bus (ODIN's thrusters).</description>
      </entry>
      <entry value="5" name="ESC_CONNECTION_TYPE_DSHOT">
        <description>DShot.</description>
      </entry>
    </enum>
    <enum name="ESC_FAILURE_FLAGS" bitmask="true">
      <description>ESC fault bits of ESC_INFO.failure_flags (standard MAVLink values).</description>
      <entry value="0" name="ESC_FAILURE_NONE">
        <description>No fault.</description>
      </entry>
      <entry value="1" name="ESC_FAILURE_OVER_CURRENT">
        <description>Current above the limit.</description>
      </entry>
      <entry value="2" name="ESC_FAILURE_OVER_VOLTAGE">
        <description>Voltage above the limit.</description>
      </entry>
      <entry value="4" name="ESC_FAILURE_OVER_TEMPERATURE">
        <description>Temperature above the limit.</description>
      </entry>
      <entry value="8" name="ESC_FAILURE_OVER_RPM">
        <description>Speed above the limit.</description>
      </entry>
      <entry value="16" name="ESC_FAILURE_INCONSISTENT_CMD">
        <description>The ESC got a command it could not use (out of range, timed out, stale).</description>
      </entry>
      <entry value="32" name="ESC_FAILURE_MOTOR_STUCK">
        <description>The motor does not turn as commanded.</description>
      </entry>
      <entry value="64" name="ESC_FAILURE_GENERIC">
        <description>Any other ESC fault.</description>
      </entry>
    </enum>
    <enum name="ODIN_PLAN_STATUS_TRIGGER">
      <description>Why an ODIN_PLAN_STATUS was sent.</description>
      <entry value="0" name="ODIN_PLAN_STATUS_TRIGGER_PERIODIC">
        <description>The 1 Hz stream (sent together with MISSION_CURRENT).</description>
      </entry>
      <entry value="1" name="ODIN_PLAN_STATUS_TRIGGER_MISSION_ACK">
        <description>Right after a MISSION_ACK of mission_type MAV_MISSION_TYPE_ODIN_THRUST_PLAN sent by the vehicle (end of an upload, or a refused request).</description>
      </entry>
      <entry value="2" name="ODIN_PLAN_STATUS_TRIGGER_MISSION_COUNT">
        <description>Right after the MISSION_COUNT answering a download request (MISSION_REQUEST_LIST).</description>
      </entry>
    </enum>
    <enum name="MAV_MISSION_TYPE">
      <entry value="200" name="MAV_MISSION_TYPE_ODIN_THRUST_PLAN">
        <description>ODIN thrust plan: the items are ODIN_PLAN_ITEM messages (timed thrust knots), not MISSION_ITEM_INT. Upload, download and acks use the ordinary mission protocol messages with this mission_type.</description>
      </entry>
    </enum>
    <enum name="ODIN_MODE">
      <description>Executor modes of the ODIN flight controller: HEARTBEAT.custom_mode (odin_fc.protocol.modes.Mode), numbered as ArduSub's custom modes where the meaning matches (MANUAL 19, STABILIZE 0, GUIDED 4, ALT_HOLD 2, AUTO 3, POSHOLD 16, SURFACE 9), so ground stations that name a submarine's modes by ArduSub's table show a fitting name. MAV_MODE_FLAG_CUSTOM_MODE_ENABLED is always set; MAV_MODE_FLAG_SAFETY_ARMED in every mode but DISARMED.</description>
      <entry value="19" name="ODIN_MODE_DISARMED">
        <description>Thrusters off, not armed.</description>
      </entry>
      <entry value="0" name="ODIN_MODE_ARMED">
        <description>Armed at the surface, waiting for the mission start.</description>
      </entry>
      <entry value="4" name="ODIN_MODE_DIVE">
        <description>Closed-loop dive to the start depth.</description>
      </entry>
      <entry value="2" name="ODIN_MODE_SETTLE">
        <description>Holding depth and attitude until the settle tolerances hold.</description>
      </entry>
      <entry value="3" name="ODIN_MODE_PLAYBACK">
        <description>Open-loop playback of the stored thrust plan.</description>
      </entry>
      <entry value="16" name="ODIN_MODE_PLAN_END_HOLD">
        <description>Plan finished: holding (or surfacing, per PLAN_END_ACTION).</description>
      </entry>
      <entry value="9" name="ODIN_MODE_SURFACE">
        <description>Surfacing.</description>
      </entry>
      <entry value="30" name="ODIN_MODE_ABORT">
        <description>Aborted: thrusters at zero, the vehicle surfaces by buoyancy.</description>
      </entry>
      <entry value="31" name="ODIN_MODE_FAULT_HOLD">
        <description>A thruster fault was detected: holding depth and attitude, waiting for a replan.</description>
      </entry>
      <entry value="32" name="ODIN_MODE_LINK_HOLD">
        <description>Link-loss failsafe (FS_GCS_ENABLE 1): no ground-station heartbeat for FS_LINK_S, holding depth and attitude.</description>
      </entry>
    </enum>
    <enum name="ODIN_PLAN_CRITERION">
      <description>The optimality criterion a thrust plan was computed for (odin_fc.plan.CRITERIA).</description>
      <entry value="0" name="ODIN_PLAN_CRITERION_MIN_TIME">
        <description>Minimum time.</description>
      </entry>
      <entry value="1" name="ODIN_PLAN_CRITERION_MIN_CONSUMPTION">
        <description>Minimum consumption at fixed duration.</description>
      </entry>
      <entry value="2" name="ODIN_PLAN_CRITERION_STPP_MIN_CONSUMPTION">
        <description>Switching time parameterization, minimum consumption.</description>
      </entry>
      <entry value="3" name="ODIN_PLAN_CRITERION_STPP_MIN_TIME">
        <description>Switching time parameterization, minimum time.</description>
      </entry>
      <entry value="4" name="ODIN_PLAN_CRITERION_MANUAL">
        <description>Written by hand.</description>
      </entry>
    </enum>
    <enum name="ODIN_SIM_STEP_FLAGS" bitmask="true">
      <description>Options of an ODIN_SIM_STEP grant.</description>
      <entry value="1" name="ODIN_SIM_STEP_PAUSE_ON_MODE_CHANGE">
        <description>Stop early, after the first tick in which the flight controller changed mode (seen on CAN in its FC_STATUS frame), so the ground station reacts at that tick.</description>
      </entry>
    </enum>
    <enum name="ODIN_SIM_CLOCK_STATE">
      <description>What the simulator's clock is doing.</description>
      <entry value="0" name="ODIN_SIM_CLOCK_STATE_FREE">
        <description>Not gated: vehicle time runs on its own (as fast as possible or paced).</description>
      </entry>
      <entry value="1" name="ODIN_SIM_CLOCK_STATE_PAUSED">
        <description>Gated and stopped at the granted time: every frame and MAVLink message of the ticks before time_usec has been sent.</description>
      </entry>
      <entry value="2" name="ODIN_SIM_CLOCK_STATE_PAUSED_ON_MODE_CHANGE">
        <description>Gated and stopped before the granted time because the flight controller changed mode in the last tick.</description>
      </entry>
      <entry value="3" name="ODIN_SIM_CLOCK_STATE_ENDED">
        <description>The run has ended (duration reached, stopped, or failed); no more time will pass.</description>
      </entry>
    </enum>
    <enum name="ODIN_THRUSTER_FAULT_KIND">
      <description>What the flight controller believes a faulty thruster delivers (its identification). Every kind maps to the delivered-thrust model thrust = gain * command + bias, clamped to [thrust_min, thrust_max] of ODIN_THRUSTER_FAULT.</description>
      <entry value="0" name="ODIN_THRUSTER_FAULT_KIND_HEALTHY">
        <description>No fault (sent when a detection is cleared, e.g. at disarm).</description>
      </entry>
      <entry value="1" name="ODIN_THRUSTER_FAULT_KIND_DEAD">
        <description>Delivers no thrust: gain 0, bias 0.</description>
      </entry>
      <entry value="2" name="ODIN_THRUSTER_FAULT_KIND_STUCK">
        <description>Delivers a fixed thrust whatever it is asked: gain 0, bias = the measured thrust.</description>
      </entry>
      <entry value="3" name="ODIN_THRUSTER_FAULT_KIND_WEAK">
        <description>Delivers a fraction of what it is asked: gain in (0, 1), bias 0; its bounds are scaled by the gain.</description>
      </entry>
      <entry value="4" name="ODIN_THRUSTER_FAULT_KIND_SILENT">
        <description>Sends no (fresh) status: what it delivers is not known; treated as not usable (gain 0), bias unknown (NaN).</description>
      </entry>
      <entry value="5" name="ODIN_THRUSTER_FAULT_KIND_PHANTOM">
        <description>Its status agrees with the command but the vehicle's motion shows an unexplained thrust along its axis (model-based detection): gain and bias estimated from the estimator's innovations.</description>
      </entry>
      <entry value="6" name="ODIN_THRUSTER_FAULT_KIND_UNKNOWN">
        <description>Detected as faulty but not identified: treated as not usable (gain 0).</description>
      </entry>
    </enum>
    <enum name="ODIN_FAULT_EVIDENCE" bitmask="true">
      <description>Which detectors saw the fault.</description>
      <entry value="1" name="ODIN_FAULT_EVIDENCE_ESC_FLAGS">
        <description>The ESC raised a hardware fault bit.</description>
      </entry>
      <entry value="2" name="ODIN_FAULT_EVIDENCE_STUCK">
        <description>The reported thrust did not move while the command did.</description>
      </entry>
      <entry value="4" name="ODIN_FAULT_EVIDENCE_THRUST">
        <description>Reported thrust differs from the ESC lag model of the command.</description>
      </entry>
      <entry value="8" name="ODIN_FAULT_EVIDENCE_CURRENT">
        <description>Reported current differs from the current law of the expected thrust.</description>
      </entry>
      <entry value="16" name="ODIN_FAULT_EVIDENCE_SILENT">
        <description>No fresh status frame (none at all, or only repeated counters).</description>
      </entry>
      <entry value="32" name="ODIN_FAULT_EVIDENCE_MODEL">
        <description>The estimator's innovations show a wrench nobody commanded, isolated to this thruster.</description>
      </entry>
      <entry value="64" name="ODIN_FAULT_EVIDENCE_FOREIGN">
        <description>Another node on the CAN bus keeps commanding this thruster: it is not under the flight controller's command.</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="290" name="ESC_INFO">
      <description>Slowly changing ESC data, meant for about 1 Hz: online bits, faults, error counts, temperatures. Four ESCs per message; ESC_STATUS has the fast data. (Standard MAVLink message, declared here because pymavlink 2.4.50's common.xml lacks it.)</description>
      <field type="uint8_t" name="index">Index of the first ESC in this message (0, 4, 8, ...).</field>
      <field type="uint64_t" name="time_usec" units="us">Time stamp (since boot or UNIX epoch).</field>
      <field type="uint16_t" name="counter">Counter of ESC data packets received.</field>
      <field type="uint8_t" name="count">Number of ESCs in all ESC_INFO messages; entries past it are unused.</field>
      <field type="uint8_t" name="connection_type" enum="ESC_CONNECTION_TYPE">How the ESCs are connected.</field>
      <field type="uint8_t" name="info" display="bitmask">Online bits: bit i set means ESC index+i is online.</field>
      <field type="uint16_t[4]" name="failure_flags" enum="ESC_FAILURE_FLAGS" display="bitmask">Fault bits of each ESC.</field>
      <field type="uint32_t[4]" name="error_count">Errors each ESC reported since boot.</field>
      <field type="int16_t[4]" name="temperature" units="cdegC" invalid="[INT16_MAX]">Temperature of each ESC; INT16_MAX if not known.</field>
    </message>
    <message id="291" name="ESC_STATUS">
      <description>Fast ESC data, meant for about 10 Hz: speed, voltage and current of four ESCs. (Standard MAVLink message, declared here because pymavlink 2.4.50's common.xml lacks it.)</description>
      <field type="uint8_t" name="index">Index of the first ESC in this message (0, 4, 8, ...).</field>
      <field type="uint64_t" name="time_usec" units="us">Time stamp (since boot or UNIX epoch).</field>
      <field type="int32_t[4]" name="rpm" units="rpm">Motor speed of each ESC, negative when reversing.</field>
      <field type="float[4]" name="voltage" units="V">Voltage at each ESC; NaN if not measured.</field>
      <field type="float[4]" name="current" units="A">Current through each ESC.</field>
    </message>
    <message id="50200" name="ODIN_PLAN_ITEM">
      <description>One knot of an ODIN thrust plan, sent in answer to MISSION_REQUEST_INT (mission_type MAV_MISSION_TYPE_ODIN_THRUST_PLAN) on upload and download. Thrust is linear between knots; two knots at the same time make a step. The per-plan fields (plan_id, failed_mask, criterion, params_hash) are the same in every item of a plan; the receiver rejects a plan whose items disagree.</description>
      <field type="uint8_t" name="target_system">System ID</field>
      <field type="uint8_t" name="target_component">Component ID</field>
      <field type="uint16_t" name="seq">Knot index, 0 .. count-1.</field>
      <field type="uint8_t" name="mission_type" enum="MAV_MISSION_TYPE">Always MAV_MISSION_TYPE_ODIN_THRUST_PLAN.</field>
      <field type="uint32_t" name="plan_id">Plan identity (odin_fc.plan.plan_identity over the float32 knots and the failed set), the same in every item of a transfer: the receiver keeps to the plan_id of the first item it gets and ignores items of another plan.</field>
      <field type="float" name="time" units="s">Knot time from the start of playback.</field>
      <field type="float[8]" name="thrust" units="N">Thrust of thrusters 1..8 at this knot.</field>
      <field type="uint8_t" name="failed_mask">Failed thrusters of the plan: bit i-1 set means thruster i is failed (held at 0 N).</field>
      <field type="uint8_t" name="criterion" enum="ODIN_PLAN_CRITERION">Criterion the plan was computed for.</field>
      <field type="uint32_t" name="params_hash">First 4 bytes (little-endian) of the SHA-256 of the vehicle parameter file the plan was computed for; 0 if unknown. The vehicle rejects a plan computed for other parameters.</field>
    </message>
    <message id="50201" name="ODIN_PLAN_STATUS">
      <description>The thrust plan on board. Carries the plan identity that newer common.xml versions put in MISSION_ACK.opaque_id and MISSION_CURRENT.mission_id (absent from the common.xml this dialect builds on). Sent right after every MISSION_ACK the vehicle sends for mission_type MAV_MISSION_TYPE_ODIN_THRUST_PLAN, right after the MISSION_COUNT of a download, and at 1 Hz with MISSION_CURRENT.</description>
      <field type="uint8_t" name="target_system">System the preceding MISSION_ACK/MISSION_COUNT was addressed to; 0 in the periodic stream.</field>
      <field type="uint8_t" name="target_component">Component the preceding MISSION_ACK/MISSION_COUNT was addressed to; 0 in the periodic stream.</field>
      <field type="uint8_t" name="trigger" enum="ODIN_PLAN_STATUS_TRIGGER">Why this message was sent.</field>
      <field type="uint8_t" name="mission_type" enum="MAV_MISSION_TYPE">Always MAV_MISSION_TYPE_ODIN_THRUST_PLAN.</field>
      <field type="uint32_t" name="plan_id">Identity of the plan in force on board (odin_fc.plan.plan_identity); 0: no plan.</field>
      <field type="uint16_t" name="n_knots">Knots of that plan; 0: no plan.</field>
      <field type="uint8_t" name="result" enum="MAV_MISSION_RESULT" invalid="UINT8_MAX">Trigger MISSION_ACK: the result of that ack. Otherwise: the result of the last upload since boot, UINT8_MAX if none.</field>
      <field type="uint8_t" name="mission_state" enum="MISSION_STATE">Playback state, as in MISSION_CURRENT.mission_state.</field>
    </message>
    <message id="50210" name="ODIN_SIM_STEP">
      <description>SITL lockstep with the ground station: lets the simulator's clock run up to time_usec of vehicle time (simulator component, MAV_COMP_ID_USER1). A simulator started with a gated clock does not pass a granted time; it answers every grant with ODIN_SIM_CLOCK when it stops. The same contract lets a ground station drive a hardware-in-the-loop bench. A grant at or before the current time is answered at once (a clock query).</description>
      <field type="uint8_t" name="target_system">System ID</field>
      <field type="uint8_t" name="target_component">Component ID</field>
      <field type="uint32_t" name="seq">Grant number, echoed in ODIN_SIM_CLOCK.</field>
      <field type="uint64_t" name="time_usec" units="us">Vehicle time up to which the clock may run.</field>
      <field type="uint8_t" name="flags" enum="ODIN_SIM_STEP_FLAGS" display="bitmask">Options.</field>
    </message>
    <message id="50211" name="ODIN_SIM_CLOCK">
      <description>The simulator's clock, sent when it stops at a grant (answering ODIN_SIM_STEP) and when the run ends.</description>
      <field type="uint32_t" name="seq">The last ODIN_SIM_STEP grant number served.</field>
      <field type="uint64_t" name="time_usec" units="us">Vehicle time now: every tick before it has run.</field>
      <field type="uint32_t" name="tick">The next control tick to run.</field>
      <field type="uint8_t" name="state" enum="ODIN_SIM_CLOCK_STATE">What the clock is doing.</field>
      <field type="uint8_t" name="fc_mode">The flight controller's mode in its last FC_STATUS frame (HEARTBEAT custom_mode numbers); UINT8_MAX if none seen.</field>
    </message>
    <message id="50220" name="ODIN_THRUSTER_FAULT">
      <description>The flight controller's identification of one faulty thruster. Sent when a thruster is declared faulty, each time its identification changes, and again at 1 Hz for every latched fault while armed (so a ground station that connects late learns them); a HEALTHY report follows a cleared fault. The delivered thrust is modelled as gain * command + bias clamped to [thrust_min, thrust_max]: a replanner plans delivered thrust within those bounds (dead [0, 0], stuck [s, s], weak gain * Table II bounds).</description>
      <field type="uint64_t" name="time_usec" units="us">Vehicle time of this report.</field>
      <field type="uint64_t" name="detected_usec" units="us">Vehicle time of the detection (latched).</field>
      <field type="uint64_t" name="evidence_usec" units="us">Vehicle time of the first inconsistent observation of the detection.</field>
      <field type="uint8_t" name="thruster">Thruster number, 1..8.</field>
      <field type="uint8_t" name="kind" enum="ODIN_THRUSTER_FAULT_KIND">What the thruster is identified as.</field>
      <field type="uint8_t" name="evidence" enum="ODIN_FAULT_EVIDENCE" display="bitmask">Which detectors saw it.</field>
      <field type="float" name="gain">Estimated gain from command to delivered thrust (1 healthy, 0 dead or stuck); NaN if unknown.</field>
      <field type="float" name="gain_sigma">Standard deviation of the gain estimate; NaN if unknown.</field>
      <field type="float" name="bias" units="N">Estimated thrust delivered on top of gain * command (the stuck thrust for STUCK); NaN if unknown.</field>
      <field type="float" name="bias_sigma" units="N">Standard deviation of the bias estimate; NaN if unknown.</field>
      <field type="float" name="thrust_min" units="N">Lower bound of the thrust this thruster can deliver now (for the replanner and the allocator).</field>
      <field type="float" name="thrust_max" units="N">Upper bound of the thrust this thruster can deliver now.</field>
    </message>
  </messages>
</mavlink>
