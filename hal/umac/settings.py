"""The ``hal.umac`` configuration section: the UMAC (Turbo PMAC2) backend and its card emulator.

Keys marked ``assumption=True`` are UNCONFIRMED facts about the card, the amplifiers or the
mechanics (see docs/umac.md): they stay configurable and must be verified on the machine.
``config/umac.yaml`` lists every value with a comment.
"""

from __future__ import annotations

from rtctl.config.spec import Key, Section

__all__ = ["UMAC_SECTION", "KILL_COMMANDS", "EMULATOR_SECTION"]

KILL_COMMANDS = ("motor_k", "ctrl_k", "ctrl_response")


def _v4(kind, value, **kw) -> Key:
    return Key(kind, list(value) if isinstance(value, (list, tuple)) else [value] * 4,
               shape=(4,), **kw)


_MOTORS = Section("The four motors: slider i is driven by motor numbers[i].", {
    "numbers": _v4(int, [1, 2, 3, 4], lo=1, hi=32,
                   doc="Turbo PMAC motor number (#n) of sliders 1..4"),
    "counts_per_metre": _v4(float, 13107200.0, unit="1/m", lo=0, lo_open=True, assumption=True,
                            doc="encoder counts per metre of slider travel (resolution / lead)"),
    "sign": _v4(int, 1, choices=(-1, 1),
                doc="+1 if positive counts move the slider along its +coordinate, else -1"),
    "offset_m": _v4(float, 0.0, unit="m", assumption=True,
                    doc="slider coordinate at count 0 (absolute encoders: measure on the machine)"),
})

_DRIVE = Section("Ball screw, motor and amplifier: force -> torque -> percent of Ixx69.", {
    "screw_lead_m": _v4(float, 0.01, unit="m", lo=0, lo_open=True, assumption=True,
                        doc="screw lead: slider travel per motor revolution"),
    "screw_efficiency": _v4(float, 1.0, lo=0, lo_open=True, hi=1, assumption=True,
                            doc="eta in T = F lead / (2 pi eta); 1 when the controller's model "
                                "carries the screw's efficiency (machine.drive_train."
                                "screw_efficiency: the command F is then the motor-side force), "
                                "else the screw's efficiency"),
    "motor_max_torque_nm": _v4(float, 7.2, unit="N m", lo=0, lo_open=True, assumption=True,
                               doc="maximum motor torque (HF-KP73 catalogue value, UNCONFIRMED)"),
    "amplifier_max_torque_at_volts": Key(float, 8.0, unit="V", lo=0, lo_open=True, hi=10,
                                         assumption=True,
                                         doc="torque-command voltage giving the maximum torque "
                                             "(MR-J3-A TC input: +-8 V, UNCONFIRMED)"),
    "amplifier_torque_percent_at_max_volts": Key(
        float, 100.0, unit="%", lo=0, lo_open=True, hi=1000, assumption=True,
        doc="torque at that voltage in percent of the motor maximum (amplifier parameter PC13)"),
    "ixx69": _v4(int, 26214, lo=1, hi=32767, assumption=True,
                 doc="expected Ixx69 output limit in DAC units (26214 = 8.0 V); the card's "
                     "value must match or the backend refuses to configure"),
})

_CARD = Section("Card settings checked or written at start-up.", {
    "i3": Key(int, 2, choices=(2, 3), doc="I3 handshake mode written at start-up (2: ACK, no LF)"),
    "i6": Key(int, 1, choices=(1,), doc="I6 error reporting written at start-up (<BELL>ERRnnn<CR>)"),
    "i4": Key(int, 0, choices=(0,), nullable=True, assumption=True,
              doc="I4=0 written at start-up (no checksums; whether they apply on Ethernet is "
                  "UNCONFIRMED); null = leave as is"),
    "firmware_regex": Key(str, r"^\d+\.\d+", doc="the answer to 'ver' must match this regex"),
    "allowed_cids": Key(int, [], shape=(None,), lo=0, assumption=True,
                        doc="card IDs accepted from 'cid'; empty = any (the UMAC Turbo CID is "
                            "UNCONFIRMED: put the value your card reports)"),
    "expected_i10": Key(int, None, nullable=True, lo=1,
                        doc="refuse when the card's I10 servo period differs; null = any"),
    "require_protection": Key(bool, True,
                              doc="refuse to activate when Ixx11 = 0, a soft limit Ixx13/Ixx14 is "
                                  "0, I2T (Ixx57/Ixx58) is 0 or the heartbeat PLC is not running"),
    "allow_unprotected": Key(bool, False,
                             doc="override require_protection (bench tests without load only)"),
    "kill_command": Key(str, "motor_k", choices=KILL_COMMANDS, assumption=True,
                        doc="motor_k: '#1K#2K#3K#4K' as a command line; ctrl_k: the Ctrl-K byte "
                            "inside GETRESPONSE; ctrl_response: Ctrl-K via CTRL_RESPONSE"),
    "servo_counter": Key(str, "M0", doc="M-variable read every cycle, defined on the card as "
                                        "M0->X:$0,0,24,U (the servo-cycle counter)"),
})

_HEARTBEAT = Section("Host heartbeat checked by the PLC in hal/umac/heartbeat.plc.", {
    "variable": Key(str, "P100", doc="written with a new value in every cycle's command line"),
    "tripped_variable": Key(str, "P101", doc="set to 1 by the PLC when it killed the motors"),
    "scan_variable": Key(str, "P102", doc="incremented by the PLC on every scan (alive check)"),
    "timeout_variable": Key(str, "P103", doc="the PLC's timeout, written at start-up"),
    "timeout_servo_cycles": Key(int, 226, lo=2, hi=10_000_000,
                                doc="kill when the heartbeat has not changed for this many servo "
                                    "cycles (226 = 100 ms at 2.2588 kHz)"),
    "send_margin_servo_cycles": Key(int, 45, lo=0, hi=10_000_000,
                                    doc="the host sends no output once its last confirmed "
                                        "exchange is older than timeout_servo_cycles less this "
                                        "margin (45 = 20 ms at 2.2588 kHz); it trips instead"),
})

_OUTPUT = Section("Per-cycle outputs: M-variables on each motor's filter-result register (the "
                  "'variable O-command'). Writing them cannot re-enable a killed amplifier.", {
    "variables": _v4(str, ["M1101", "M1201", "M1301", "M1401"],
                     doc="M-variable written every cycle for sliders 1..4 (DAC units)"),
    "registers": _v4(str, ["X:$0000BA,8,16,S", "X:$00013A,8,16,S", "X:$0001BA,8,16,S",
                           "X:$00023A,8,16,S"], assumption=True,
                     doc="definition of each variable, written at start-up: motor n's "
                         "filter-result register, 16-bit DAC units (UNCONFIRMED: inferred from "
                         "the non-Turbo X:$003A and Turbo motor blocks of $80; verify)"),
})

EMULATOR_SECTION = Section("The card emulator (sim_hal.emulator, 'rtctl emulate').", {
    "bind": Key(str, "127.0.0.1", doc="listen address (the port is hal.umac.port)"),
    "allow_non_loopback": Key(bool, False, doc="allow binding an address other than loopback"),
    "i10": Key(int, 3713707, lo=100_000, hi=100_000_000,
               doc="servo period in 1/8388608 ms (3713707 = 2.2588 kHz)"),
    "firmware_version": Key(str, "1.947", doc="answer to 'ver'"),
    "cid": Key(int, 602413, lo=0, doc="answer to 'cid' (a documented Turbo PMAC2 card ID)"),
    "card_type": Key(str, "TURBO2", doc="answer to 'type'"),
    "wvalue_byteorder": Key(str, "big", choices=("big", "little"),
                            doc="how the emulated card reads wValue / wIndex"),
    "error_reply_ends_with_ack": Key(bool, False, doc="append ACK to <BELL>ERRnnn<CR>"),
    "latency_us": Key(float, 0.0, unit="us", lo=0, hi=1e6, doc="extra delay of every reply"),
    "jitter_us": Key(float, 0.0, unit="us", lo=0, hi=1e6, doc="uniform random extra delay"),
    "tick_hz": Key(float, 200.0, unit="Hz", lo=1, hi=100_000,
                   doc="rate of the PLC scans (the heartbeat watchdog) and of the catch-up "
                       "while no command arrives; timed faults land within one tick"),
    "seed": Key(int, 1, lo=0, doc="RNG seed of the jitter"),
    "ixx11": Key(int, 32000, lo=0, doc="initial fatal following error limit (1/16 count)"),
    "ixx13": Key(float, 1.0e8, doc="initial positive soft limit [counts] (0 = off)"),
    "ixx14": Key(float, -1.0e8, doc="initial negative soft limit [counts] (0 = off)"),
    "ixx57": Key(int, 16384, lo=0, hi=32767, doc="initial I2T continuous limit (DAC units)"),
    "ixx58": Key(int, 4000, lo=0, doc="initial I2T integrated limit (DAC-fraction^2 x servo "
                                         "cycles in this emulator's simplified model)"),
    "hold_kp": Key(float, 2.0e6, unit="N/m", lo=0, doc="closed-loop (J/, A) position gain"),
    "hold_kd": Key(float, 8.0e3, unit="N s/m", lo=0, doc="closed-loop (J/, A) damping gain"),
    "plc_file": Key("path", None, nullable=True,
                    doc="PLC program executed by the emulated card; null = hal/umac/heartbeat.plc"),
    "run_plc": Key(bool, True, doc="execute the PLC (as loaded and enabled on the card)"),
    "inject": Key(str, [], shape=(None,),
                  doc="faults: kind[:arg...][@t_s], e.g. amp_fault:2@1.5 (see docs/umac.md)"),
})

UMAC_SECTION = Section("The Delta Tau UMAC (Turbo PMAC2) backend over the PMAC Ethernet protocol.", {
    "host": Key(str, "127.0.0.1", doc="card address (factory default 192.6.94.5)"),
    "port": Key(int, 1025, lo=1, hi=65535, doc="card TCP port"),
    "connect_timeout_s": Key(float, 2.0, unit="s", lo=0, lo_open=True, hi=60,
                             doc="bound on one connection attempt"),
    "setup_timeout_s": Key(float, 1.0, unit="s", lo=0, lo_open=True, hi=60,
                           doc="deadline of each start-up and shut-down exchange"),
    "exchange_timeout_fraction": Key(float, 0.8, lo=0, lo_open=True, hi=100,
                                     doc="deadline of the per-cycle exchange, as a fraction of "
                                         "the loop period"),
    "receive_spin_us": Key(float, 0.0, unit="us", lo=0, hi=20000,
                           doc="window in which the cycle polls for its reply without blocking "
                               "(a busy core, no scheduler wake-up) before it blocks; 0 = block"),
    "read_status": Key(bool, True, doc="read '#n?' of the four motors in every cycle"),
    "max_line_chars": Key(int, 255, lo=32, hi=1492, assumption=True,
                          doc="longest command line sent (the card's limit is UNCONFIRMED)"),
    "wvalue_byteorder": Key(str, "big", choices=("big", "little"), assumption=True,
                            doc="byte order of the header's wValue/wIndex (sources disagree)"),
    "error_reply_ends_with_ack": Key(bool, False, assumption=True,
                                     doc="whether an ACK follows <BELL>ERRnnn<CR> on Ethernet"),
    "motors": _MOTORS,
    "drive": _DRIVE,
    "card": _CARD,
    "heartbeat": _HEARTBEAT,
    "output": _OUTPUT,
    "emulator": EMULATOR_SECTION,
})
