# crossview workers on CPU: scale with `kubectl scale deploy/crossview-worker --replicas=N`.
# Their token is the crossview-worker-token Secret's (server.yaml says how to make it); a pod
# waits for the Secret. The cache is the pod's own (emptyDir): blobs and rig folders by sha256.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: crossview-worker
  labels: {app.kubernetes.io/name: crossview, app.kubernetes.io/component: worker}
spec:
  replicas: 2
  selector:
    matchLabels: {app.kubernetes.io/name: crossview, app.kubernetes.io/component: worker}
  template:
    metadata:
      labels: {app.kubernetes.io/name: crossview, app.kubernetes.io/component: worker}
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 1000
        runAsGroup: 1000
        fsGroup: 1000
      # SIGTERM: the worker checkpoints its run and releases it to the queue; give it the time.
      terminationGracePeriodSeconds: 120
      containers:
        - name: worker
          image: crossview:latest
          command: ["crossview", "worker", "--server", "http://crossview-server:8000", "--cache-dir", "/cache"]
          env:
            - name: CROSSVIEW_WORKER_TOKEN
              valueFrom:
                secretKeyRef: {name: crossview-worker-token, key: token}
            - name: CROSSVIEW_WORKER_THREADS
              value: "2"  # = the CPU request
            # A spec's `init` file or `backbone_weights` is read only from here
            # (docs/security/worker-files.md); `init: run:ID` needs no file.
            - name: CROSSVIEW_WORKER_WEIGHTS_DIRS
              value: /weights
          resources:
            requests: {cpu: "2", memory: 2Gi}
          securityContext:
            allowPrivilegeEscalation: false
          volumeMounts:
            - name: cache
              mountPath: /cache
            - name: weights
              mountPath: /weights
              readOnly: true
      volumes:
        - name: cache
          emptyDir: {}
        # Empty here: replace with a volume holding the lab's checkpoints and backbone weights
        # (a ReadOnlyMany PersistentVolumeClaim, an NFS share); nothing is downloaded, ever.
        - name: weights
          emptyDir: {}
