"""Command-line front ends (installed as ``and_cli``): parse options, call the library, print."""
