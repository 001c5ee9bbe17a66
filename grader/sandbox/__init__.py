"""The grading kernel's sandbox: a launcher the kernel cannot undo (:mod:`.launcher`), its
seccomp filter (:mod:`.seccomp`), what the kernel may see (:mod:`.policy`) and the static
checks on submitted code (:mod:`.scan`)."""
