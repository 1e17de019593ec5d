# One run of 120 robots across pods: the world (and robots 0-59) in one pod behind a Service,
# robots 60-119 as remote agents in a 2-pod Indexed Job, 30 robots per pod, joined over Zenoh with
# mutual TLS. The certificates come from the Secret `cogswarm-tls` (ca.pem, world.pem, world.key,
# agent.pem, agent.key; the world's certificate names the Service, DNS:cogswarm-world), the
# run's secret from the Secret `cogswarm-run` (key `secret`):
#
#   kubectl create secret generic cogswarm-tls --from-file=ca.pem --from-file=world.pem \
#       --from-file=world.key --from-file=agent.pem --from-file=agent.key
#   kubectl create secret generic cogswarm-run --from-literal=secret=$(od -An -N8 -tu8 /dev/urandom | tr -d ' ')
#   kubectl apply -f examples/kubernetes/remote-agents.yaml
#
# The image is yours to build: any image with `cogswarm` on its PATH (cargo install --path
# orchestrator). Pod i of the agents' Job drives robots 60+30i .. 89+30i (JOB_COMPLETION_INDEX).
apiVersion: v1
kind: Service
metadata:
  name: cogswarm-world
spec:
  selector:
    app: cogswarm-world
  ports:
    - name: zenoh
      port: 7447
---
apiVersion: batch/v1
kind: Job
metadata:
  name: cogswarm-world
spec:
  backoffLimit: 0
  template:
    metadata:
      labels:
        app: cogswarm-world
    spec:
      restartPolicy: Never
      containers:
        - name: world
          image: cogswarm:latest
          command: ["cogswarm", "run", "--robots", "120", "--run-id", "k8s-run",
                    "--remote", "60-119", "--listen", "tls/0.0.0.0:7447",
                    "--tls-ca", "/tls/ca.pem", "--tls-cert", "/tls/world.pem",
                    "--tls-key", "/tls/world.key", "--out", "/results/k8s-run"]
          env:
            - name: COGSWARM_RUN_SECRET
              valueFrom: { secretKeyRef: { name: cogswarm-run, key: secret } }
          ports:
            - containerPort: 7447
          volumeMounts:
            - { name: tls, mountPath: /tls, readOnly: true }
            - { name: results, mountPath: /results }
      volumes:
        - name: tls
          secret: { secretName: cogswarm-tls }
        - name: results
          persistentVolumeClaim: { claimName: cogswarm-results }
---
apiVersion: batch/v1
kind: Job
metadata:
  name: cogswarm-agents
spec:
  completionMode: Indexed
  completions: 2
  parallelism: 2
  backoffLimitPerIndex: 0
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: agents
          image: cogswarm:latest
          command:
            - sh
            - -c
            - >-
              first=$((60 + 30 * JOB_COMPLETION_INDEX));
              exec cogswarm agents --run-id k8s-run --robots "$first-$((first + 29))"
              --connect tls/cogswarm-world:7447
              --tls-ca /tls/ca.pem --tls-cert /tls/agent.pem --tls-key /tls/agent.key
              --log-dir /results/k8s-run/remote-logs/$JOB_COMPLETION_INDEX
              --checkpoint-dir /tmp/ckpt
          env:
            - name: COGSWARM_RUN_SECRET
              valueFrom: { secretKeyRef: { name: cogswarm-run, key: secret } }
          volumeMounts:
            - { name: tls, mountPath: /tls, readOnly: true }
            - { name: results, mountPath: /results }
      volumes:
        - name: tls
          secret: { secretName: cogswarm-tls }
        - name: results
          persistentVolumeClaim: { claimName: cogswarm-results }
