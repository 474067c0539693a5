"""The one error type a user can cause (a scenario file, a CLI argument, a log file, a missing
system package); the CLI prints its message on one line and exits 2, without a traceback."""


class UserError(Exception):
    """Something the user can fix; the message names the file/key/argument and what was expected."""


EGL_HELP = ("offscreen rendering needs EGL: install it with "
            "`sudo apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri` "
            "(MUJOCO_GL=egl; on a machine with a display MUJOCO_GL=glfw also works)")
