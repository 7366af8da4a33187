# rtctl on the real machine: the Delta Tau UMAC (Turbo PMAC2) card over TCP.
#
#   rtctl run --hal umac --config config/umac.yaml
#   rtctl emulate --config config/umac.yaml --port 1025      # the same card, emulated
#
# Sections not given here take the schema defaults (the paper's machine, see
# config/default.yaml). Every hal.umac key is listed below with its unit in [brackets].
# Lines marked "VERIFY" are assumptions (UNCONFIRMED in the sources, see docs/umac.md):
# check each one on the machine before the first run with power on the amplifiers.
#
# Before the first run: load hal/umac/heartbeat.plc into the card (and SAVE), set the
# protections (Ixx11, Ixx13, Ixx14, Ixx57, Ixx58) and Ixx69, and measure the round trip
# (docs/umac.md, "Measuring the link") to choose loop.rate_hz. Bring-up order: rtctl probe --hal
# umac --config config/umac.yaml (writes runs/probe.yaml: rate and deadline), then rtctl
# commission --hal umac --config config/umac.yaml --config runs/probe.yaml (writes
# runs/commission.yaml: mapping, signs, encoder scales, offsets); later runs add both overlays.

loop:
  mode: realtime        # the card runs on the wall clock
  # [Hz] choose from the measured round trip (docs/umac.md, "Measuring the link"). On the
  # shared 2-core development VM, against the emulator, one exchange paced at 500 Hz took
  # median 0.4 ms but more than 1.6 ms (0.8 x 2 ms) in about 1 % of cycles and up to 5-11 ms,
  # so 500 Hz tripped within seconds; 250 Hz with the deadline below runs. Re-measure on the
  # machine before raising it.
  rate_hz: 250

# The UMAC exchange carries the outputs computed from the previous reply, so the loop has one
# cycle of measurement delay. The paper's gains with the printed law (35) then need about 4 kHz
# (rtctl gain-check --config config/umac.yaml --delay 1 --set controller.law=printed
#  --set controller.gains.Lambda=[600,600,600] --set controller.gains.k=[400,400,400]), which a
# TCP link cannot carry. This set uses the form that enforces the reaching law (33), whose gains
# are rates (1/s), at a bandwidth that passes the gain check at 250 Hz for every delay the link
# accepts: the reply deadline below is 2 periods, so delays 1 and 2 cycles (hal.umac
# max_delay_cycles = ceil(exchange_timeout_fraction); rtctl gain-check --config
# config/umac.yaml --delay 1, then --delay 2: both stable; --delay 3 is not, minimum 313 Hz).
# Lambda = k = 60 1/s passed --delay 1 only (minimum stable rate 284 Hz at delay 2); Lambda =
# k = 40 1/s and Lambda = 80, k = 30 1/s pass delays 1 and 2 too but tracked worse against the
# emulator (p95 0.7 to 1.4 mm against 0.37 / 0.46 mm in y / z, a few runs on the loaded
# development VM). rtctl run --hal sim --fast --duration 3: 0.18 / 0.27 mm max (0.14 / 0.20
# mm with 60 / 60).
controller:
  law: reaching
  gains:
    Lambda: [60, 60, 60]      # [1/s] sliding-surface slope
    k: [40, 40, 40]           # [1/s] reaching rate of s (reaching form)
  forward_kinematics:
    # the default cap of 10 was reached now and then on the card's readings (1/32-count
    # resolution, sampled on its servo grid) and one run in about ten tripped not_converged;
    # 30 iterations cost about 15 us, a real non-convergence still trips
    max_iterations: 30

hal:
  sim:
    delay_cycles: 1            # 'rtctl run --hal sim --config config/umac.yaml' models the same delay
  umac:
    host: 127.0.0.1            # card address; the factory default is 192.6.94.5
    port: 1025                 # card TCP port (every known client uses 1025)
    connect_timeout_s: 2.0     # [s] bound on one connection attempt
    setup_timeout_s: 1.0       # [s] deadline of each start-up and shut-down exchange
    # per-cycle reply deadline as a fraction of the loop period: 2.0 x 4 ms = 8 ms. A reply later
    # than one period costs an overrun (counted; loop.overrun trips when they are frequent), one
    # later than the deadline trips at once; the heartbeat PLC stays the backstop (100 ms).
    # The link accepts up to ceil(2.0) = 2 cycles of delay: the gains above pass the gain check
    # for delays 1 and 2 (raise it only with gains that pass every delay up to its ceiling)
    exchange_timeout_fraction: 2.0
    # poll for the cycle's reply without blocking for up to this long before blocking (a busy
    # core; worth it only with the loop on a core of its own and a card that answers within the
    # window: rtctl probe measures its reply time); 0 = block at once
    receive_spin_us: 0.0
    read_status: true          # read '#n?' of the four motors every cycle (amp enabled / faults)
    max_line_chars: 255        # VERIFY: longest command line the card accepts (>= 255 assumed)
    wvalue_byteorder: big      # VERIFY: byte order of wValue/wIndex (only CTRL_RESPONSE uses it)
    error_reply_ends_with_ack: false   # VERIFY: does an ACK follow <BELL>ERRnnn<CR> on Ethernet?

    motors:
      numbers: [1, 2, 3, 4]    # Turbo PMAC motor (#n) of sliders 1..4
      # [1/m] VERIFY: encoder counts per metre of slider travel (encoder resolution / lead)
      counts_per_metre: [13107200.0, 13107200.0, 13107200.0, 13107200.0]
      sign: [1, 1, 1, 1]       # +1: positive counts move the slider along +z_i (a +O must give +counts)
      offset_m: [0.0, 0.0, 0.0, 0.0]   # [m] VERIFY: slider coordinate at count 0 (measure)

    drive:
      screw_lead_m: [0.01, 0.01, 0.01, 0.01]    # [m] VERIFY: slider travel per motor revolution
      # eta in T = F lead / (2 pi eta): 1, because machine.drive_train.screw_efficiency already
      # turns the slider force into the motor-side command F (a second eta would add 11 %)
      screw_efficiency: [1.0, 1.0, 1.0, 1.0]    # VERIFY: with the model's eta, see docs/umac.md
      motor_max_torque_nm: [7.2, 7.2, 7.2, 7.2] # [N m] VERIFY: HF-KP73 maximum torque
      amplifier_max_torque_at_volts: 8.0        # [V] VERIFY: MR-J3-A gives its maximum torque at +-8 V
      amplifier_torque_percent_at_max_volts: 100.0   # [%] VERIFY: amplifier parameter PC13
      # VERIFY: the card's Ixx69 (26214 = 8.0 V: O100 = maximum torque); must equal the card
      ixx69: [26214, 26214, 26214, 26214]

    card:
      i3: 2                    # written at start-up: acknowledge with ACK, no LF
      i6: 1                    # written at start-up: errors as <BELL>ERRnnn<CR>
      i4: 0                    # VERIFY: written at start-up (no checksums); null = leave as is
      firmware_regex: '^\d+\.\d+'   # the answer to 'ver' must match
      allowed_cids: []         # VERIFY: put the card ID 'cid' reports (empty = accept any)
      expected_i10: null       # refuse if the servo period I10 differs; null = any
      require_protection: true # refuse when Ixx11 = 0, Ixx13/Ixx14 = 0, Ixx57/Ixx58 = 0 or no heartbeat PLC
      allow_unprotected: false # override the above (bench tests without load only)
      kill_command: motor_k    # VERIFY: motor_k ('#1K#2K#3K#4K'), ctrl_k (Ctrl-K in a line), ctrl_response
      servo_counter: M0        # defined on the card as M0->X:$0,0,24,U

    heartbeat:                 # keep in step with hal/umac/heartbeat.plc
      variable: P100           # a new value in every cycle's line
      tripped_variable: P101   # 1 after the PLC killed the motors
      scan_variable: P102      # PLC scan counter (must advance: the PLC is running)
      timeout_variable: P103   # the PLC's timeout, written at start-up
      timeout_servo_cycles: 226   # kill after this many servo cycles without a change (100 ms at 2.2588 kHz)
      # the host sends no output once its last confirmed exchange is older than the timeout
      # less this margin (45 = 20 ms at 2.2588 kHz): it trips instead (docs/umac.md)
      send_margin_servo_cycles: 45

    output:                    # per-cycle outputs: M-variables on the filter-result registers
      variables: [M1101, M1201, M1301, M1401]   # written every cycle, DAC units (32767 = 10 V)
      # VERIFY: each motor's filter-result register (the "variable O-command"); written by the
      # host at start-up as M1101->... ; inferred from the non-Turbo X:$003A and Turbo motor
      # blocks of $80, UNCONFIRMED. VERIFY in the Turbo memory map before the first powered run
      registers: ['X:$0000BA,8,16,S', 'X:$00013A,8,16,S', 'X:$0001BA,8,16,S', 'X:$00023A,8,16,S']

    emulator:                  # used only by 'rtctl emulate' / sim_hal.emulator
      bind: 127.0.0.1          # listen address (loopback only unless allow_non_loopback)
      allow_non_loopback: false
      i10: 3713707             # servo period [1/8388608 ms] (2.2588 kHz)
      firmware_version: '1.947'
      cid: 602413
      card_type: TURBO2
      wvalue_byteorder: big
      error_reply_ends_with_ack: false
      latency_us: 0.0          # [us] extra delay of every reply
      jitter_us: 0.0           # [us] uniform random extra delay
      tick_hz: 200.0           # [Hz] PLC scans (heartbeat watchdog), catch-up while the host is silent
      seed: 1
      ixx11: 32000             # initial protections of the emulated motors
      ixx13: 1.0e8
      ixx14: -1.0e8
      ixx57: 16384
      ixx58: 4000
      hold_kp: 2.0e6           # [N/m] closed-loop hold (J/, A)
      hold_kd: 8.0e3           # [N s/m]
      plc_file: null           # null = hal/umac/heartbeat.plc
      run_plc: true
      inject: []               # faults, e.g. [amp_fault:2@1.5] (docs/umac.md)
