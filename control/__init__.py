"""seeker: control layer — the 1 kHz controller of a search trial.

Modules (one concept each):

- :mod:`control.computed_torque`: task-space inverse dynamics with Pinocchio
  (:class:`~control.computed_torque.ComputedTorque`) and the configuration-time torque
  envelope check (:func:`~control.computed_torque.torque_envelope`);
- :mod:`control.reference`: the planner's search profile and Ruckig return streamed into
  task space (:class:`~control.reference.ReferenceStreamer`, :class:`~control.reference.Phase`);
- :mod:`control.safety`: :class:`~control.safety.StopReason` and the per-cycle
  :class:`~control.safety.SafetyMonitor`;
- :mod:`control.bringup`: CANopen bring-up and shutdown (:class:`~control.bringup.BringUp`);
- :mod:`control.loop`: the cycle as a phase machine (:class:`~control.loop.ControlLoop`,
  :class:`~control.outcome.LoopOutcome`); :mod:`control.phases`: its phases and the one
  transition table (:class:`~control.phases.LoopPhase`, :data:`~control.phases.TRANSITIONS`);
  :mod:`control.locate`: where the tool was at an edge, and LOCATE and CROSS of an area
  search located by the chord; :mod:`control.outcome`: what the loop measured;
- :mod:`control.pacing`: realtime or lockstep SYNC (:class:`~control.pacing.Pacing`,
  :class:`~control.pacing.Pacer`), the real-time measures of a trial and the controlled stop
  Ctrl-C/SIGTERM request (:class:`~control.pacing.StopRequest`);
- :mod:`control.feedback`: the frames of one SYNC decoded into the controller's feedback;
- :mod:`control.settle`: at-rest detection over a window of cycles;
- :mod:`control.actuator`: what the torques do — the drives, or a dry run;
- :mod:`control.plans`: what a search runs — a :class:`~control.plans.LinePlan` or an
  :class:`~control.plans.AreaPlan`, told apart once by :func:`~control.plans.plan_search`;
  :mod:`control.coins`: the typed coin (:class:`~control.coins.CoinOnPath`,
  :class:`~control.coins.CoinInPlane`) and where a plan places it;
  :mod:`control.area_expect`: an area plan's one expected total time;
- :mod:`control.trial`: the one plan path of a trial (:func:`~control.trial.plan_trial`:
  configuration + robot + policy + coin → :class:`~control.trial.TrialPlan`), then run it over
  a bus (:func:`~control.trial.run_controller`);
- :mod:`control.telemetry`: what the loop tells the outside world (non-blocking sinks).

``control`` imports ``drivers`` and ``planner`` only, never ``sim``: it talks to the
simulator exactly as to real drives, through CAN frames.
"""
