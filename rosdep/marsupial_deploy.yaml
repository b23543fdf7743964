# rosdep keys for the Python modules rosdistro has no key for (checked against rosdistro's
# rosdep/python.yaml: no rosbags, mcap or dask). Register once, then `rosdep update`:
#   echo "yaml file://$PWD/rosdep/marsupial_deploy.yaml" | \
#     sudo tee /etc/ros/rosdep/sources.list.d/50-marsupial-deploy.list
# pip keys install with pip; on Ubuntu 24.04 (PEP 668) see docs/ros_interface.md. Dask (only for
# `--scheduler` sweeps) comes from the distribution's packages.
python3-mcap-pip:
  debian:
    pip:
      packages: [mcap]
  ubuntu:
    pip:
      packages: [mcap]
python3-rosbags-pip:
  debian:
    pip:
      packages: [rosbags]
  ubuntu:
    pip:
      packages: [rosbags]
python3-dask-distributed:
  debian: [python3-dask, python3-distributed]
  ubuntu: [python3-dask, python3-distributed]
