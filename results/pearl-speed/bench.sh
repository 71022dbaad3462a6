#!/bin/bash
# Paused-machine PEARL step times: before (main f20166b, tensor) vs after (8bd704d, host and tensor), alternating.
cd /work/main
export LD_LIBRARY_PATH=/work/main/.mujoco/lib
N=200
for round in 1 2; do
for cfg in "before:/work/bg/native-f20166b:" "host:/work/bg/native-pearl-8bd704d:--engine host" "tensor:/work/bg/native-pearl-8bd704d:--engine tensor"; do
  IFS=: read label bin args <<< "$cfg"
  d=/tmp/pearl-idle-$label-$round; rm -rf $d
  /usr/bin/time -f "%e %U" -o /tmp/ptime-$label $bin pearl-train --data /work/main/data/cv16k --steps $N --run $d $args > /dev/null 2>&1
  per=$(awk -F, -v n=$N 'NR==1{for(i=1;i<=NF;i++) if($i=="seconds"||$i=="wall_s"||$i=="elapsed_s") c=i} NR>1 && $1==50 {a=$c} NR>1 && $1==n {b=$c} END {printf "%.1f", (b-a)/(n-50)*1000}' $d/steps.csv)
  echo "round $round $label: $per ms/step (steps 50-$N); wall/cpu s $(cat /tmp/ptime-$label)"
done; done
