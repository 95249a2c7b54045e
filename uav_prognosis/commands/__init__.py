"""Sub-commands of ``uav-prognosis``: every public module here is one (see ``uav_prognosis.cli``)."""
