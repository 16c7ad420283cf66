--@@HEADER@@
-- The script's own code (everything but the generated kernels) is the template
-- agvfmu/onboard/template.lua; each part names the Python it mirrors.

-- ------------------------------------------------------------------ parameters
local PREFIX = "AGV_"
local PARAMS = {
@@PARAMS@@
}
assert(param:add_table(@@TABLE_KEY@@, PREFIX, #PARAMS), "AGV: cannot add the AGV_ parameter table")
for i = 1, #PARAMS do
  assert(param:add_param(@@TABLE_KEY@@, i, PARAMS[i][1], PARAMS[i][2]), "AGV: cannot add AGV_" .. PARAMS[i][1])
end
local P = {} -- the parameters by name, AGV_ left out (P.ENABLE is AGV_ENABLE)
for i = 1, #PARAMS do P[PARAMS[i][1]] = Parameter(PREFIX .. PARAMS[i][1]) end

-- ------------------------------------------------------------------ elementary functions
local sin, cos, sqrt, abs, exp = math.sin, math.cos, math.sqrt, math.abs, math.exp
local min, max, huge = math.min, math.max, math.huge
local PI, TAU = math.pi, 2.0 * math.pi

-- math.copysign of Python: |a| with the sign of b (a zero's sign included)
local function copysign(a, b)
  local m = abs(a)
  if b < 0.0 or (b == 0.0 and 1.0 / b < 0.0) then return -m end
  return m
end

-- agvfmu.core.wrap_angle: into (-pi, pi], unchanged inside; floor modulo (Lua's % is Python's)
local function wrap(a)
  if a > -PI and a <= PI then return a end
  local w = PI - (PI - a) % TAU
  if w <= -PI then w = w + TAU end
  return w
end

local function finite(a)
  return a == a and a > -huge and a < huge
end

-- ------------------------------------------------------------------
-- generated kernels
@@KERNELS@@
-- ------------------------------------------------------------------ the trajectory and the vehicle
@@ARRAYS@@

local MODE_NAMES = { @@MODE_NAMES@@ }
local SEV_INFO, SEV_WARNING = 6, 4
local CAUSE_TEXT = { @@CAUSE_TEXT@@ }
local CAUSE_SEVERITY = { @@CAUSE_SEVERITY@@ }

local function mode_name(mode)
  return MODE_NAMES[mode] or tostring(mode)
end

-- ------------------------------------------------------------------ the reference (agvfmu.core.trajectory)
--@@BEGIN ROUTE@@
-- Route: segment starts placed once per run (Route.__post_init__), sampled with the segment
-- found as Route.sample's bisect finds it
local SEG_X, SEG_Y, SEG_TH = {}, {}, {}
for i = 1, @@SEG_N@@ do SEG_X[i], SEG_Y[i], SEG_TH[i] = 0.0, 0.0, 0.0 end

local function place_reference(x0, y0, theta0)
  local x, y, theta, s = x0, y0, theta0, 0.0
  for i = 1, @@SEG_N@@ do
    SEG_X[i], SEG_Y[i], SEG_TH[i] = x, y, theta
    x, y, theta, s = agv_route_join(x, y, theta, s, SEG_LEN[i], SEG_KAPPA[i])
  end
end

local function reference(t)
  local s, v, dv = agv_route_progress(t, @@ROUTE_SPEED@@, @@ROUTE_RAMP@@, 0.0, @@ROUTE_DURATION@@, @@ROUTE_LENGTH@@)
  local i = @@SEG_N@@
  while i > 1 and SEG_S[i] > s do i = i - 1 end
  return agv_route_sample(s, v, dv, SEG_X[i], SEG_Y[i], SEG_TH[i], SEG_KAPPA[i], SEG_S[i])
end
--@@END ROUTE@@
--@@BEGIN CONSTANT@@
-- ConstantCurvature from the placed start pose
local ref_x0, ref_y0, ref_theta0 = 0.0, 0.0, 0.0

local function place_reference(x0, y0, theta0)
  ref_x0, ref_y0, ref_theta0 = x0, y0, theta0
end

local function reference(t)
  return agv_constant_curvature(t, ref_x0, ref_y0, ref_theta0, @@REF_V@@, @@REF_OMEGA@@, 0.0)
end
--@@END CONSTANT@@

--@@BEGIN PREDICT@@
-- ------------------------------------------------------------------ the predictor
-- agvfmu.core.response.DelayPredictor over ChannelAlignment's response: a RoverModel of the
-- lead model (both dead times 0: a command acts from the instant it is given), its sub-steps
-- recorded in a ring that pose_at searches; ChannelAlignment's delay line. Preallocated.
local M = {} -- the model's state: time, pose, speed and yaw channels, their limited setpoints and targets, the pending commands
local H_T, H_X, H_Y, H_TH, H_V, H_W = {}, {}, {}, {}, {}, {} -- the recorded sub-steps (a ring)
for i = 1, @@HISTORY@@ do H_T[i], H_X[i], H_Y[i], H_TH[i], H_V[i], H_W[i] = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0 end
local A_T, A_V, A_W = {}, {}, {} -- the alignment's delay line (a ring)
for i = 1, @@ALIGN@@ do A_T[i], A_V[i], A_W[i] = 0.0, 0.0, 0.0 end

local function model_reset()
  M.t, M.x, M.y, M.th, M.v, M.w, M.lv, M.lw = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
  M.vt, M.wt, M.seg = 0.0, 0.0, 0.0
  M.v_due, M.v_val, M.w_due, M.w_val = huge, 0.0, huge, 0.0 -- one pending command per channel
  M.h_next, M.h_count, M.h_dropped = 1, 0, false
  M.a_first, M.a_count = 1, 0
  M.short = false
end
model_reset()

-- RoverModel._move: the segment recorded, then the exact arc
local function model_move(t, v, omega, dt)
  local i = M.h_next
  H_T[i], H_X[i], H_Y[i], H_TH[i], H_V[i], H_W[i] = t, M.x, M.y, M.th, v, omega
  M.h_next = i % @@HISTORY@@ + 1
  if M.h_count < @@HISTORY@@ then M.h_count = M.h_count + 1 else M.h_dropped = true end
  M.x, M.y, M.th = agv_move(M.x, M.y, M.th, v, omega, dt)
end

-- RoverModel._advance
local function model_substeps(dt)
  if not @@HAS_DYNAMICS@@ then
    M.v, M.w, M.lv, M.lw = M.vt, M.wt, M.vt, M.wt
    model_move(M.seg, M.vt, agv_deliver(M.wt, M.vt), dt)
    M.seg = M.seg + dt
    return
  end
  local n = max(1, math.ceil(dt / @@INTERNAL_STEP@@ - 1e-9))
  if n > @@MAX_SUBSTEPS@@ then n = @@MAX_SUBSTEPS@@ end -- a late update: longer sub-steps, bounded work
  local sub = dt / n
  local v, w, lv, lw, vt, wt, seg = M.v, M.w, M.lv, M.lw, M.vt, M.wt, M.seg
  for i = 0, n - 1 do
    local v_mean, w_mean
    lv, v, v_mean = agv_speed_channel(lv, v, vt, sub)
    lw, w, w_mean = agv_yaw_channel(lw, w, wt, sub)
    model_move(seg + i * sub, v_mean, agv_deliver(w_mean, v_mean), sub)
  end
  M.v, M.w, M.lv, M.lw = v, w, lv, lw
  M.seg = seg + dt
end

-- RoverModel.advance with follow_dead_time's schedule (agvfmu.core.plant)
local function model_advance(t)
  if t <= M.t then return end
  local h = t - M.t
  M.seg = M.t
  local tol = @@DEAD_TIME_TOLERANCE@@ * h
  local s = M.t
  while true do
    local due_at = min(M.v_due, M.w_due)
    if due_at <= s + tol then
      if M.v_due < huge and (M.w_due == huge or M.v_due <= M.w_due) then
        M.vt, M.v_due = M.v_val, huge
      else
        M.wt, M.w_due = M.w_val, huge
      end
    else
      if not (s < t - tol) then break end
      local untl = min(t, due_at)
      model_substeps(untl - s)
      s = untl
    end
  end
  M.t = t
end

-- RoverModel.command (the lead model's dead times are 0: due at t)
local function model_command(t, v, omega)
  model_advance(t)
  M.v_due, M.v_val = t + @@SPEED_DEAD_TIME@@, @@SPEED_GAIN@@ * v
  M.w_due, M.w_val = t + @@YAW_DEAD_TIME@@, omega
end

-- RoverModel.pose_at: the last segment that starts at or before t (bisect_right - 1)
local function model_pose_at(t)
  local count = M.h_count
  if count == 0 then return M.x, M.y, M.th end
  local lo, hi = 0, count -- logical 0 = the oldest kept
  local oldest = (M.h_next - count - 1) % @@HISTORY@@ + 1
  while lo < hi do
    local mid = (lo + hi) // 2
    if t < H_T[(oldest + mid - 1) % @@HISTORY@@ + 1] then hi = mid else lo = mid + 1 end
  end
  local k = max(0, lo - 1)
  if k == 0 and M.h_dropped and H_T[oldest] > t then M.short = true end
  local i = (oldest + k - 1) % @@HISTORY@@ + 1
  return agv_pose_at(t, M.t, M.x, M.y, M.th, H_T[i], H_X[i], H_Y[i], H_TH[i], H_V[i], H_W[i])
end

-- ChannelAlignment.send and _held
local function align_held(t, hold, column, initial)
  if hold == 0.0 then return column[(M.a_first + M.a_count - 2) % @@ALIGN@@ + 1] end
  local chosen = initial
  for k = 0, M.a_count - 1 do
    local i = (M.a_first + k - 1) % @@ALIGN@@ + 1
    if A_T[i] > t - hold + @@ALIGN_TOLERANCE@@ then break end
    chosen = column[i]
  end
  return chosen
end

local function align_send(t, v, omega)
  if M.a_count == @@ALIGN@@ then M.short = true; return 0.0, 0.0 end
  local i = (M.a_first + M.a_count - 1) % @@ALIGN@@ + 1
  A_T[i], A_V[i], A_W[i] = t, v, omega
  M.a_count = M.a_count + 1
  while M.a_count > 1 and A_T[M.a_first % @@ALIGN@@ + 1] <= t - @@ALIGN_LONGEST@@ + @@ALIGN_TOLERANCE@@ do
    M.a_first, M.a_count = M.a_first % @@ALIGN@@ + 1, M.a_count - 1
  end
  return align_held(t, @@HOLD_SPEED@@, A_V, 0.0), align_held(t, @@HOLD_YAW@@, A_W, 0.0)
end
--@@END PREDICT@@

-- ------------------------------------------------------------------ a run
local IDLE, RUNNING, STOPPING = 0, 1, 2
-- the run: its state, number, tick, the zero setpoints left, its start (ms), gains and limits
local R = { state = IDLE, run = 0, tick = 0, zeros = 0, t0 = 0, logging = true }
-- agvfmu.mavlink.safety.FaultWatch's state, and the two numbers of the latest stop's message (a, b)
local F = { a = 0.0, b = 0.0 }

local function say(severity, text)
  gcs:send_text(severity, "AGV: " .. text)
end

local function positive(parameter)
  local value = parameter:get()
  return value ~= nil and value > 0.0, value
end

local function cause_text(code)
  if code == @@CAUSE_MODE@@ then return string.format(CAUSE_TEXT[code], mode_name(F.a)) end
  return string.format(CAUSE_TEXT[code], F.a, F.b)
end

-- the end of a run: zero speed and turn rate, the cause said and logged
local function finish(code, x, y, theta)
  vehicle:set_desired_turn_rate_and_speed(0.0, 0.0)
  say(CAUSE_SEVERITY[code], string.format("run %d stop: %s", R.run, cause_text(code)))
  if R.logging then
    logger:write("AGVS", "R,N,St,X,Y,H,A,B", "HIBfffff", R.run, R.tick, code,
      x or (0.0 / 0.0), y or (0.0 / 0.0), theta or (0.0 / 0.0), F.a, F.b)
  end
  R.state, R.zeros = STOPPING, @@FINAL_STOP_SETPOINTS@@ - 1
end

-- FaultWatch.pose: a non-finite pose, or one that moved further than the speed limit allows
local function pose_fault(ms, x, y, theta)
  if not (finite(x) and finite(y) and finite(theta)) then return @@CAUSE_POSE_NOT_FINITE@@ end
  local px, py, pms, had = F.prev_x, F.prev_y, F.prev_ms, F.have_prev
  F.prev_ms, F.prev_x, F.prev_y, F.have_prev = ms, x, y, true
  if not had or R.speed_max <= 0.0 then return nil end
  local dt = max((ms - pms) * 1e-3, ms * 0.001 - pms * 0.001, 0.0)
  local jump = sqrt((x - px) * (x - px) + (y - py) * (y - py))
  local allowed = R.speed_max * dt + R.jump_margin
  if jump > allowed then
    F.a, F.b = jump, dt
    return @@CAUSE_POSE_JUMP@@
  end
  return nil
end

-- FaultWatch.tracking: diverging, the heading lost after convergence, the commands pinned
local function tracking_fault(now, x_e, y_e, theta_e, at_limits)
  local e = sqrt(x_e * x_e + y_e * y_e)
  F.smallest = min(F.smallest, e)
  if e > F.smallest + R.max_error then F.a = e; return @@CAUSE_DIVERGING@@ end
  if e < @@CONVERGED_ERROR@@ then
    if F.inside_since < 0.0 then F.inside_since = now end
    F.converged = F.converged or now - F.inside_since >= @@CONVERGED_TIME@@
  else
    F.inside_since = -1.0
  end
  if F.converged and abs(theta_e) > R.heading_max then F.a = theta_e; return @@CAUSE_HEADING@@ end
  if at_limits then
    if F.pinned_since < 0.0 then F.pinned_since = now end
    local pinned = now - F.pinned_since
    if pinned > R.pinned_max then F.a = pinned; return @@CAUSE_PINNED@@ end
  else
    F.pinned_since = -1.0
  end
  return nil
end

-- why no run may start or go on now, or nil
local function vehicle_cause()
  local mode = vehicle:get_mode()
  if mode ~= @@GUIDED@@ then F.a = mode; return @@CAUSE_MODE@@ end
  if not arming:is_armed() then return @@CAUSE_DISARMED@@ end
  if not ahrs:healthy() then return @@CAUSE_EKF@@ end
  return nil
end

local function read_pose()
  local ned = ahrs:get_relative_position_NED_origin()
  if ned == nil then return nil end
  return agv_pose(ned:x(), ned:y(), ahrs:get_yaw_rad())
end

local function refuse(code)
  say(SEV_WARNING, "not started: " .. cause_text(code))
  P.ENABLE:set_and_save(0)
end

--@@BEGIN MAP@@
-- SpeedBias.update: how much faster the pose moves than the speed the vehicle reports (the one its
-- speed loop closes on), from the pose's move and the reported velocity's integral between poses
local B = { have = false, t = 0.0, x = 0.0, y = 0.0, th = 0.0, v = 0.0, along = 0.0, reported = 0.0,
            elapsed = 0.0, bias = 0.0, on = false }
local function speed_bias_reset(on)
  B.have, B.along, B.reported, B.elapsed, B.bias, B.on = false, 0.0, 0.0, 0.0, 0.0, on
end
local function speed_bias(now, x, y, theta)
  local vel = ahrs:get_velocity_NED()
  if vel == nil then return end
  local v = agv_forward(vel:x(), vel:y(), theta)
  if B.have and now > B.t then
    B.along, B.reported, B.elapsed, B.bias = agv_speed_bias(
      B.along, B.reported, B.elapsed, B.v, x - B.x, y - B.y, B.th, theta, v, now - B.t)
  end
  if (not B.have) or now > B.t then B.have, B.t, B.x, B.y, B.th, B.v = true, now, x, y, theta, v end
end
--@@END MAP@@

-- one tick of a run at ms since its start (the gateway's Gateway._tick, onboard)
local function track(ms)
  R.tick = R.tick + 1
  local now = ms * 0.001
  local cause = vehicle_cause()
  if P.ENABLE:get() < 0.5 then cause = @@CAUSE_STOPPED@@ end
  if cause ~= nil then return finish(cause) end
  if (ms - R.last) * 0.001 > R.stale then F.a = (ms - R.last) * 0.001; return finish(@@CAUSE_STALE@@) end
  R.last = ms
  local x, y, theta = read_pose()
  if x == nil then return finish(@@CAUSE_NO_POSITION@@) end
  cause = pose_fault(ms, x, y, theta)
  if cause ~= nil then return finish(cause, x, y, theta) end
--@@BEGIN MAP@@
  if B.on then speed_bias(now, x, y, theta) end
--@@END MAP@@
  -- the law's input: the pose predicted to when the setpoint acts (Compensator.law_input)
  local lx, ly, ltheta = x, y, theta
--@@BEGIN PREDICT@@
  model_advance(now)
  local sx, sy, stheta = model_pose_at(now - @@POSE_DELAY@@ - @@LEAD@@)
  lx, ly, ltheta = agv_predict(x, y, theta, sx, sy, stheta, M.x, M.y, M.th)
--@@END PREDICT@@
  local lead = now + @@LEAD@@ - now -- Compensator.law_input's lead: now + predictor.lead - arrival
  local t_law = now + lead
  local xr, yr, thr, vr, wr, dvr, dwr = reference(t_law)
  local left, right, v_cmd, w_cmd, x_e, y_e, theta_e, saturated = agv_tracker(
    xr, yr, thr, vr, wr, dvr, dwr, lx, ly, ltheta, R.k1, R.k2, R.k3, R.k4,
    @@WHEEL_RADIUS@@, @@TRACK_WIDTH@@, @@WHEEL_SPEED_MAX@@)
  if not (finite(left) and finite(right) and finite(v_cmd) and finite(w_cmd) and finite(x_e)
          and finite(y_e) and finite(theta_e)) then
    return finish(@@CAUSE_LAW_NOT_FINITE@@, x, y, theta)
  end
  -- Gateway._command: the limits, the faults, then the vehicle's delivery
  local speed_max, yaw_rate_max = R.speed_max, R.yaw_rate_max
  -- CommandPipeline.limit: pinned is the law's own command beyond a limit, or the wheel limit
  local v, w, limited = agv_limit(left, right, speed_max, yaw_rate_max)
  cause = tracking_fault(now, x_e, y_e, theta_e, saturated or limited > 0.5)
  if cause ~= nil then return finish(cause, x, y, theta) end
--@@BEGIN MAP@@
  local speed_now = v
--@@BEGIN PREDICT@@
  model_advance(now)
  speed_now = M.v
--@@END PREDICT@@
  -- CommandPipeline.send: mapped, within the limits again (one factor), the predictor told it, aligned
  v, w = agv_command(v, w, speed_now, vr, yaw_rate_max, dvr, dwr)
  v, w = agv_scale(v, w, speed_max, yaw_rate_max)
--@@BEGIN PREDICT@@
  model_command(now, v, w)
  v, w = align_send(now, v, w)
  if M.short then return finish(@@CAUSE_HISTORY@@, x, y, theta) end
--@@END PREDICT@@
  -- the speed the vehicle's loop is asked for the pose to move at the mapped one (SpeedBias)
  if B.on then v = agv_less_bias(v, B.bias, speed_max) end
--@@END MAP@@
  local yaw_rate, turn_deg = agv_setpoint(w)
  vehicle:set_desired_turn_rate_and_speed(turn_deg, v)
  if R.logging then
    -- the reference at the measured pose's own instant, and the error there
    local t_pose = now - @@POSE_DELAY@@
    local xm, ym, thm = reference(t_pose)
    local exm, eym, ethm = agv_error(x, y, theta, xm, ym, thm)
    local run, n = R.run, R.tick
    logger:write("AGVT", "R,N,T,XR,YR,HR,VR,WR,X,Y,H,St", "HIfffffffffB",
      run, n, t_law, xr, yr, thr, vr, wr, x, y, theta, 1)
    logger:write("AGVC", "R,N,DV,DW,VC,WC,WL,WW,Sa,VS,YS", "HIffffffBff",
      run, n, dvr, dwr, v_cmd, w_cmd, left, right, saturated and 1 or 0, v, yaw_rate)
    logger:write("AGVE", "R,N,XE,YE,HE,XL,YL,HL,Ld", "HIfffffff", run, n, x_e, y_e, theta_e, lx, ly, ltheta, lead)
    logger:write("AGVM", "R,N,TM,XM,YM,HM,EX,EY,EH", "HIfffffff", run, n, t_pose, xm, ym, thm, exm, eym, ethm)
  end
  if R.duration > 0.0 and now >= R.duration then
    F.a = R.duration
    return finish(@@CAUSE_TRACKED@@, x, y, theta)
  end
end

-- a run starts: the vehicle checked, the parameters read, the reference placed on the pose
local function start(now_ms)
  local cause = vehicle_cause()
  if cause ~= nil then return refuse(cause) end
  local x, y, theta = read_pose()
  if x == nil then return refuse(@@CAUSE_NO_POSITION@@) end
  if not (finite(x) and finite(y) and finite(theta)) then return refuse(@@CAUSE_POSE_NOT_FINITE@@) end
  local ok1, ok2, ok3, ok4
  ok1, R.k1 = positive(P.K1)
  ok2, R.k2 = positive(P.K2)
  ok3, R.k3 = positive(P.K3)
  ok4, R.k4 = positive(P.K4)
  if not (ok1 and ok2 and ok3 and ok4) then return refuse(@@CAUSE_GAINS@@) end
  -- VehicleSession.limits_cause: AGV_SPD_MAX and AGV_YAW_MAX within WP_SPEED and ATC_STR_RAT_MAX;
  -- each limit known, finite and > 0 (given, or the vehicle's), else no run
  local wp_speed = param:get("WP_SPEED")
  local speed_max = P.SPD_MAX:get()
  if wp_speed ~= nil and finite(wp_speed) and wp_speed > 0.0 then
    if speed_max > 0.0 then speed_max = min(speed_max, wp_speed) else speed_max = wp_speed end
  end
  if not (finite(speed_max) and speed_max > 0.0) then return refuse(@@CAUSE_NO_SPEED_LIMIT@@) end
  local yaw_rate_max = P.YAW_MAX:get()
  local turn_rate = param:get("ATC_STR_RAT_MAX")
  if turn_rate ~= nil and finite(turn_rate) and turn_rate > 0.0 then
    if yaw_rate_max > 0.0 then
      yaw_rate_max = min(yaw_rate_max, agv_radians(turn_rate))
    else
      yaw_rate_max = agv_radians(turn_rate)
    end
  end
  if not (finite(yaw_rate_max) and yaw_rate_max > 0.0) then return refuse(@@CAUSE_NO_YAW_RATE_LIMIT@@) end
  R.speed_max, R.yaw_rate_max = speed_max, yaw_rate_max
  R.duration, R.logging = P.DUR:get(), P.LOG:get() > 0.5
  R.max_error, R.heading_max = P.MAX_ERR:get(), P.HDG_MAX:get()
  R.pinned_max, R.jump_margin, R.stale = P.PIN_TIME:get(), P.JUMP:get(), P.STALE:get()
  local absolute = P.ABS:get() > 0.5
  if absolute then
    place_reference(@@REF_X0@@, @@REF_Y0@@, @@REF_THETA0@@)
  else
    place_reference(agv_place(@@REF_X0@@, @@REF_Y0@@, @@REF_THETA0@@, @@START_X@@, @@START_Y@@, @@START_THETA@@,
      x, y, theta))
  end
--@@BEGIN PREDICT@@
  model_reset()
--@@END PREDICT@@
--@@BEGIN MAP@@
  speed_bias_reset(P.VBIAS:get() > 0.5)
--@@END MAP@@
  F.have_prev, F.prev_ms, F.prev_x, F.prev_y = false, 0, 0.0, 0.0
  F.smallest, F.converged, F.inside_since, F.pinned_since, F.a, F.b = huge, false, -1.0, -1.0, 0.0, 0.0
  R.run, R.tick, R.t0, R.last, R.state = R.run + 1, 0, now_ms, 0, RUNNING
  if R.logging then
    logger:write("AGVR", "R,X0,Y0,H0,SM,YM,K1,K2,K3,K4,Ld,Ab", "HffffffffffB", R.run, x, y, theta,
      speed_max, yaw_rate_max, R.k1, R.k2, R.k3, R.k4, @@LEAD@@, absolute and 1 or 0)
  end
  say(SEV_INFO, string.format("run %d started at %.2f, %.2f, %.2f", R.run, x, y, theta))
  track(0)
end

local function update()
  -- ms since boot as a Lua integer (32 bits on ArduPilot): it wraps after 24.8 days, and the
  -- difference of two, a run's time, is right across the wrap
  local now_ms = millis():toint()
  if R.state == RUNNING then
    track(now_ms - R.t0)
  elseif R.state == STOPPING then
    vehicle:set_desired_turn_rate_and_speed(0.0, 0.0)
    R.zeros = R.zeros - 1
    if R.zeros <= 0 then
      if P.EXIT:get() > 0.5 and vehicle:get_mode() == @@GUIDED@@ then vehicle:set_mode(@@HOLD@@) end
      P.ENABLE:set_and_save(0)
      R.state = IDLE
    end
  elseif P.ENABLE:get() > 0.5 then
    start(now_ms)
  end
  return update, @@PERIOD_MS@@
end

P.ENABLE:set_and_save(0) -- a saved 1 never starts a run at boot
say(SEV_INFO, @@READY_TEXT@@)
return update, @@PERIOD_MS@@
