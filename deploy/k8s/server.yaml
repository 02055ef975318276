# The crossview server: one replica on a volume of its own (blobs: images, masks, recordings,
# checkpoints), the database from the crossview-database Secret (postgres.yaml, or an external
# URL). Its first start prints a user token and a worker token to `kubectl logs
# deploy/crossview-server`; put the worker token in the Secret the workers read (worker.yaml):
#   kubectl create secret generic crossview-worker-token --from-literal=token=cv_...
# Later starts create and print none (server/cli/first_start.py; docs/service.md, "Kubernetes").
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: crossview-data
  labels: {app.kubernetes.io/name: crossview, app.kubernetes.io/component: server}
spec:
  accessModes: ["ReadWriteOnce"]
  resources:
    requests: {storage: 50Gi}
---
apiVersion: v1
kind: Service
metadata:
  name: crossview-server
  labels: {app.kubernetes.io/name: crossview, app.kubernetes.io/component: server}
spec:
  selector: {app.kubernetes.io/name: crossview, app.kubernetes.io/component: server}
  ports:
    - name: http
      port: 8000
      targetPort: http
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: crossview-server
  labels: {app.kubernetes.io/name: crossview, app.kubernetes.io/component: server}
spec:
  replicas: 1  # one server per data volume (ReadWriteOnce); workers scale instead
  strategy:
    type: Recreate  # the old pod lets go of the volume before the new one mounts it
  selector:
    matchLabels: {app.kubernetes.io/name: crossview, app.kubernetes.io/component: server}
  template:
    metadata:
      labels: {app.kubernetes.io/name: crossview, app.kubernetes.io/component: server}
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 1000  # the image's crossview user
        runAsGroup: 1000
        fsGroup: 1000    # the volume writable by it
      containers:
        - name: server
          image: crossview:latest
          command:
            - sh
            - -c
            - >-
              crossview token first-start &&
              exec crossview serve --host 0.0.0.0 --port 8000 --workers 0 --allowed-host crossview-server
          ports:
            - name: http
              containerPort: 8000
          env:
            - name: CROSSVIEW_DATA_DIR
              value: /data
            - name: CROSSVIEW_DATABASE_URL
              valueFrom:
                secretKeyRef: {name: crossview-database, key: url}
            - name: PGPASSWORD  # libpq's: the URL needs no password (an external URL may hold its own)
              valueFrom:
                secretKeyRef: {name: crossview-database, key: password, optional: true}
          # The kubelet sends Host: <pod IP>, which the server refuses (docs/security/origins.md):
          # the probes name it localhost.
          startupProbe:
            httpGet:
              path: /api/health
              port: http
              httpHeaders: [{name: Host, value: localhost}]
            periodSeconds: 5
            failureThreshold: 60  # migrations on a first start
          readinessProbe:
            httpGet:
              path: /api/health
              port: http
              httpHeaders: [{name: Host, value: localhost}]
            periodSeconds: 10
          livenessProbe:
            httpGet:
              path: /api/health
              port: http
              httpHeaders: [{name: Host, value: localhost}]
            periodSeconds: 20
            timeoutSeconds: 5
            failureThreshold: 3
          resources:
            requests: {cpu: 500m, memory: 1Gi}
          securityContext:
            allowPrivilegeEscalation: false
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: crossview-data
