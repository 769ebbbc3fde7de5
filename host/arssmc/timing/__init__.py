"""``arssmc timing``: does this controller, at this rate, fit the ATmega2560? A verdict with figures.

:func:`arssmc.timing.report.timing_report` measures and checks:

1. **Step time.** The generated firmware runs each trajectory (``--trajectory T[,T...]``; by
   default the spec's when it names a file, else I and II; the firmware embeds its trajectory,
   so there is one build per trajectory) on the emulated board in lockstep (:func:`arssmc.rig.run_hil`); every control step and its phases are timed
   exactly through the firmware's GPIOR0 markers (ids from the generated ``src/config.h``:
   1 = the step, all the work of a period once its start is due, the scheduler's
   bookkeeping around the control period included ("other" below); 2 decode, 3 estimator,
   4 reference, 5 law, 6 heun, 7 pwm, 8 telemetry):
   worst case, mean, percentiles, a histogram, per-phase worst/mean. Each figure is given
   gross (the interrupts that landed inside included) and net of interrupts: the region's
   duration minus the ISR runs inside it and simavr's 5-cycle response + RETI charge for
   each (exact: the harness attributes every ISR run to the regions it ran in). The core
   target (``--core-target-cycles``, default 16,000 = 1 ms: estimator + reference + law + Heun + PWM write <= 16,000 cycles) is judged on the
   core's own code, net of interrupts; the interrupt load counts in the CPU budget (3.).
2. **On-board counters.** The firmware's own ``step_cycles`` (``micros()`` based: 64-cycle
   resolution, from just after the step's begin marker to just before the telemetry phase),
   ``overruns`` and ``slips`` from every TELEMETRY frame, checked against the emulator's exact
   figure for the same interval and against overruns/slips recomputed from the emulator's
   step start times (a slip: a period that starts a whole period or more late, skipping the
   lost periods, which count as overruns). The slips check wants the firmware's count at its
   last frame to equal the emulator's over the same steps (mod 2^16, the counter wraps), so
   the same report read from a real board (``--board serial``) carries the figures the
   emulator vouches for here.
3. **CPU budget.** Busy cycles per period = worst step (interrupts inside it included) + the
   main loop's link decoding outside the step (``poll_serial`` is profiled: its calls outside
   marked regions, minus the cost of an empty poll) + the ISRs that ran outside both, with
   the ATmega2560's interrupt overhead that simavr does not charge (5 cycles of response,
   5 of RETI; simavr charges 5 for both). Interrupt cycles are measured per vector on the emulator
   (USART0 RX per received byte, UDRE per sent byte, timer-0 overflow every 1024 us).
   Against ``controller.cpu_budget_fraction`` of the period (default 0.7).
4. **Serial budget.** Wire bytes per period per direction (firmware/protocol.toml) against
   the line rate: 10 bits a byte on a real 8N1 UART, 11 as simavr counts; the highest
   control rate the link allows.
5. **Memory.** Flash and static RAM from the ELF's sections; the stack: its high-water mark
   measured by stack painting on the emulated board (both runs) and a static bound from the
   call graph of the final code (frames from the prologues, the deepest ISR on top), the
   larger of the two counting; the compiler's ``-fstack-usage`` frames (``.su``, pre-LTO)
   listed as a cross-check; against the 8 KB SRAM.
6. **Sampled-data stability.** Inside the boundary layer ARSSMC behaves like
   ``sigma_ddot = -(kd mu / delta) sigma_dot``: with a zero-order hold at period h it is
   stable only while ``mu < 2 delta / (kd h)`` (ARSMC: ``mu < delta (2/(kd h) - lam)``).
   The mu actually reached comes from the firmware's DIAG frames when the spec sends them
   (``board.telemetry_diag_every``), and from a float32 model run at the configured rate;
   margin and trend (still growing at the end of the run?). Plus an empirical chatter check:
   total variation per second of the applied voltages at the configured rate against a
   model run 10 times faster, averaged over each period (what a hold at the configured rate
   could follow); both runs without sensor noise, which would otherwise dominate the TV.
7. **Verdict.** FEASIBLE or INFEASIBLE with every margin and the failing reasons.

``--sweep`` extrapolates the measured cycles to other rates (CPU- and link-limited) and runs
the model at each candidate rate for the sampled-data condition with the spec's gains, on
every trajectory measured: the highest feasible rate holds for all of them.

Conventions in the figures: cycles are ATmega2560 cycles at 16 MHz; "sim" cycles are simavr's
timeline (the step regions), "hw" adds the interrupt overhead simavr leaves out.

The modules, bottom up (each imports only those above it in this list):

- :mod:`~arssmc.timing.cycles`: statistics of measured cycles, the schedule check (overruns,
  slips), the firmware/emulator cross-check, the CPU budget;
- :mod:`~arssmc.timing.link`: the serial link's budget;
- :mod:`~arssmc.timing.sampled_data`, :mod:`~arssmc.timing.chatter`: the sampled-data
  condition and the chatter check (pure figures);
- :mod:`~arssmc.timing.stack_usage`: ``.su`` frames and the static stack bound of the ELF;
- :mod:`~arssmc.timing.model`: the float32 model runs;
- :mod:`~arssmc.timing.emulator`: the firmware's build and its measuring run on the emulated board;
- :mod:`~arssmc.timing.sections`: the measured sections of the report;
- :mod:`~arssmc.timing.checks`: the checks and the verdict;
- :mod:`~arssmc.timing.sweep`: the rate sweep;
- :mod:`~arssmc.timing.report`: the report document (runs, sections, verdict, sweep);
- :mod:`~arssmc.timing.text`: the report as text;
- :mod:`~arssmc.timing.cli`: the ``arssmc timing`` command.
"""
