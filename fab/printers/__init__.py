"""Printers behind one interface; back ends chosen by the profile's connection kind."""
