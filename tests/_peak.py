"""Peak memory of a command, measured from a small launcher.

A child forked straight from the test process starts as a copy of it, and Linux keeps that
copy's size as the child's peak across exec, so late in a long pytest run a 49 MB command
measured 864 MB. ``[sys.executable, "-c", LAUNCHER, PEAK_FILE, *argv]`` runs ``argv`` from the
launcher instead and writes its peak RSS in bytes to PEAK_FILE; the exit code is the command's.
"""

LAUNCHER = (
    "import os, subprocess, sys\n"
    "p = subprocess.Popen(sys.argv[2:])\n"
    "_, status, usage = os.wait4(p.pid, 0)\n"
    "open(sys.argv[1], 'w').write(str(usage.ru_maxrss * 1024))\n"
    "sys.exit(os.waitstatus_to_exitcode(status))\n"
)
