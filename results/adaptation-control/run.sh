#!/usr/bin/env bash
# The adaptation control: each test task adapted on its own data, then on the next test task's (eval --adapt-on-tasks), for the MACAW runs of each family.
set -uo pipefail
cd "$(dirname "$0")/../.."
B=${B:-target/release/native}
export LD_LIBRARY_PATH=$PWD/.mujoco/lib
out=${OUT:-results/adaptation-control}; mkdir -p $out
row() { # name run data tasks shifted
  for s in 0 1 2; do
    M=runs/$2-seed$s/export/model.safetensors; [ -f $M ] || continue
    nice -n 5 $B eval --model $M --data $3 --tasks $4 --rollouts 10 --json > $out/$1-s$s-own.json 2>/dev/null
    nice -n 5 $B eval --model $M --data $3 --tasks $4 --rollouts 10 --adapt-on-tasks $5 --json > $out/$1-s$s-other.json 2>/dev/null
  done
}
row cheetah-vel-16k cheetah-vel-16k-macaw data/cv16k 2,7,15,23,26 7,15,23,26,2
row cheetah-dir cheetah-dir-macaw data 0,1 1,0
row ant-dir ant-dir-macaw data 6,17,23,30,41 17,23,30,41,6
row walker-params walker-params-macaw data 2,12,15,39,43 12,15,39,43,2
row cheetah-vel-ood-16k cheetah-vel-ood-16k-macaw data/cv16k 27,28,29,30,31,32,33,34,35,36,37,38,39 33,34,35,36,37,38,39,27,28,29,30,31,32
row walker-params-pertask23 walker-params-probe-macaw data/wp-pertask 2,12,15,39,43 12,15,39,43,2
row walker-params-pertask walker-params-pertask-macaw data/wp-pertask 2,12,15,39,43 12,15,39,43,2
row walker-params-50k walker-params-macaw-50k data 2,12,15,39,43 12,15,39,43,2
