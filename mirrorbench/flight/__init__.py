"""Landing flight: the paper's four-phase strategy with failsafes, two controllers, a simulated Tello
with the rendered camera in the loop, logs, and the landing Monte Carlo.

Modules (stage order: flight imports every earlier stage, nothing imports flight):

- :mod:`.drone` -- the ``Drone`` protocol (what the strategy calls) and its records (Frame,
  TelloState, Reply); :mod:`.sim` -- ``SimTello``, the lock-step simulated Tello;
  :mod:`.djitellopy_drone` -- ``DjiTelloPyDrone``, a djitellopy ``Tello`` behind the protocol;
- :mod:`.dynamics` -- Tello flight model and SDK motion primitives; :mod:`.wind` -- steady + Dryden;
- :mod:`.camera` -- the camera loop (render + sensor + H.264, or synthetic frames);
- :mod:`.perception` -- detector + pose + mirror conversion + body frame + levelling;
- :mod:`.controllers` -- ``paper`` (Eqs. 15-17, the authors' rules), ``paper_text``, ``paper_authors``
  (the authors' lateral cap and settle counter exactly, :mod:`.paper_rules`), ``cascade``;
- :mod:`.strategy` -- the landing state machine and its failsafes;
- :mod:`.log` -- flight.parquet, summary.json, the Figure-12 plot; :mod:`.replay` -- ``fly replay``;
- :mod:`.params` -- FlightParams and the signed validated-parameters file (the real-flight gate);
- :mod:`.simflight` -- one simulated landing end to end; :mod:`.montecarlo` / :mod:`.report` --
  ``mirrorbench landing``; :mod:`.rcfit` / :mod:`.rclog` -- the rc response (gain, dead time, time
  constant) fitted to a logged flight, ``mirrorbench landing fit-dynamics``; :mod:`.commands` -- the CLI.
"""

from __future__ import annotations

from mirrorbench.lazy_api import lazy_api

#: The public API: {name: module that defines it}, imported on first use.
_API = {'DjiTelloPyDrone': 'mirrorbench.flight.djitellopy_drone',
 'FlightParams': 'mirrorbench.flight.params',
 'FlightResult': 'mirrorbench.flight.strategy',
 'LandingStrategy': 'mirrorbench.flight.strategy',
 'SimTello': 'mirrorbench.flight.sim',
 'TelloClient': 'mirrorbench.flight.tello_client',
 'TelloDynamics': 'mirrorbench.flight.dynamics',
 'TelloDynamicsParams': 'mirrorbench.flight.dynamics',
 'TelloEmulator': 'mirrorbench.flight.emulator',
 'fit_rc_fopdt': 'mirrorbench.flight.rcfit',
 'fly_djitellopy': 'mirrorbench.flight.djitellopy_drone',
 'fly_simulation': 'mirrorbench.flight.simflight',
 'make_controller': 'mirrorbench.flight.controllers',
 'run_landing_experiment': 'mirrorbench.flight.montecarlo'}

__all__, __getattr__, __dir__ = lazy_api(__name__, _API)
