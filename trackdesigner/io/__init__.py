"""Files: the documents (``formats``: track and trajectory JSON, FlightGoggles and lsy
importers, Crazyflie CSV), reading and atomic writing (``files``), the built-in track
(``builtin``), vehicle files and flight logs. Imports ``core`` only."""
