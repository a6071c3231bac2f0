"""Fault injection, for tests and soaks only: no production module imports this package. A faulty serial line
(``faulty://`` URLs), faults at the workstation's inputs on a schedule, and the workstation process with them."""
